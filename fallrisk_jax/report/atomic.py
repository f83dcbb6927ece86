"""Atomic output files: every writer goes through ``atomic_path`` so a run that dies midway leaves either
the previous file or the complete new one, never a partial one.

The temporary file lives in the target's folder (so ``os.replace`` is an atomic rename on one file system),
is hidden (``.tmp_`` prefix) and keeps the target's name as its ending (``.tmp_k3j9_risk_top.png``), so
writers that infer a format from the suffix (matplotlib ``savefig``, trimesh ``export``) still see it.
It is removed on any exception, ``KeyboardInterrupt`` included; a ``SIGKILL`` can leave one behind, but its
name never matches an output name (``risk.json``, ``*/risk.json`` globs do not see it).
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from json.encoder import encode_basestring_ascii
from pathlib import Path

TMP_PREFIX = ".tmp_"
SIG_DIGITS = 6  # floats in JSON outputs: 6 significant digits (byte-identical across batch sizes)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``: on success it replaces ``path``; on any exception
    (``KeyboardInterrupt`` included) it is removed.

    The file gets the usual ``0o666 & ~umask`` mode (``mkstemp`` makes it private)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=TMP_PREFIX, suffix=f"_{path.name}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def round_floats(obj, digits: int = SIG_DIGITS):
    """``obj`` with every float rounded to ``digits`` significant digits (non-finite ones kept)."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}") if math.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [round_floats(v, digits) for v in obj]
    if hasattr(obj, "dtype") and hasattr(obj, "tolist"):  # numpy scalars and arrays
        return round_floats(obj.tolist(), digits)
    return obj


class _Other(Exception):
    """A value ``_indented`` leaves to ``json.dumps`` (a non-string key, a type JSON converts otherwise)."""


_INF = float("inf")


def _float(x: float) -> str:
    if x != x:
        return "NaN"
    if x == _INF:
        return "Infinity"
    return "-Infinity" if x == -_INF else float.__repr__(x)


def _indented(o, pad: str, step: str, out: list[str]) -> None:
    """Append to ``out`` the text ``json.dumps(o, indent=len(step), sort_keys=True)`` gives, for ``o`` at
    the indentation ``pad`` (a newline and its spaces). ``json.dumps`` with an indent runs its pure-Python
    encoder, a generator per container: this is the same text at half its time (a streamed room's
    risk.json: 0.6 -> 0.3 ms; ``tests/test_atomic.py`` checks it against ``json.dumps`` on random
    documents). Raises ``_Other`` where it would differ."""
    t = type(o)
    if t is str:
        out.append(encode_basestring_ascii(o))
    elif t is float:
        out.append(_float(o))
    elif t is int:
        out.append(int.__repr__(o))
    elif o is None:
        out.append("null")
    elif o is True:
        out.append("true")
    elif o is False:
        out.append("false")
    elif t is dict:
        if not o:
            out.append("{}")
            return
        inner = pad + step
        sep = "{" + inner
        for k in sorted(o):
            if type(k) is not str:
                raise _Other
            out.append(sep)
            out.append(encode_basestring_ascii(k))
            out.append(": ")
            _indented(o[k], inner, step, out)
            sep = "," + inner
        out.append(pad + "}")
    elif t is list or t is tuple:
        if not o:
            out.append("[]")
            return
        inner = pad + step
        sep = "[" + inner
        for v in o:
            out.append(sep)
            _indented(v, inner, step, out)
            sep = "," + inner
        out.append(pad + "]")
    else:
        raise _Other


def dumps_json(data, indent: int | None = 1, digits: int | None = SIG_DIGITS) -> str:
    """The one JSON text format of the outputs: sorted keys, floats at ``digits`` significant digits
    (``None``: full precision, for params.json), trailing newline."""
    data = data if digits is None else round_floats(data, digits)
    if indent is not None and indent > 0:  # json.dumps' own text, faster (``_indented``)
        out: list[str] = []
        try:
            _indented(data, "\n", " " * indent, out)
            return "".join(out) + "\n"
        except _Other:
            pass
    return json.dumps(data, indent=indent, sort_keys=True) + "\n"


def write_json_atomic(path: str | Path, data, indent: int | None = 1,
                      digits: int | None = SIG_DIGITS) -> Path:
    """``data`` as JSON (``dumps_json``) to ``path``, atomically."""
    return write_text_atomic(path, dumps_json(data, indent, digits))


def write_savefig_atomic(fig, path: str | Path, **kwargs) -> Path:
    """``fig.savefig`` to ``path`` atomically (the temporary name keeps the real suffix: the format)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return Path(path)

"""A point file's declared layout checked against its bytes before any reader allocates it, and the plain
parser for ASCII bodies (Open3D's readers stop at ``nan``/``inf`` or a word, or read a word as 0, and return
what they have, padded with stale memory).

Used by ``perception.io``'s PLY and PCD readers; every failure is an ``InputError`` naming the fix.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from fallrisk_jax.errors import InputError

BYTES_PER_POINT = 200  # peak memory per input point, measured: 10M points -> 1.97 GB peak RSS (score, quake)


def header_text(p: Path, n: int = 4096) -> str:
    with open(p, "rb") as fh:
        return fh.read(n).decode("latin-1")


PLY_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
             "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8,
             "float64": 8}


def check_count(p: Path, start: int, n: int, values: int, nbytes: int | None, what: str) -> None:
    """Refuse a header's point count that the data cannot hold, before Open3D reads the file: Open3D allocates
    the count (10^12 points: MemoryError) and fills what the data lacks with zeros or stale memory.

    ``values``: numbers per point in a text body; ``nbytes``: bytes per point in a binary one (None: text).
    """
    size = p.stat().st_size - start
    if nbytes is not None:
        short = n * nbytes > size
    else:  # a number and its separator take 2 bytes at least; else count the numbers
        short = 2 * n * values - 1 > size
        if not short:
            with open(p, "rb") as fh:
                fh.seek(start)
                short = len(fh.read().split()) < n * values
    if short:
        raise InputError(f"{p}: corrupt {what} (the header says {n} points, the data holds fewer); "
                         f"re-export the file")


def check_budget(p: Path, n: int, max_points: int | None) -> None:
    """Refuse a cloud of more than ``max_points`` points before its data is read (the count comes from the
    header, the array shape or a line count), naming the setting and the fixes."""
    if max_points is not None and n > max_points:
        raise InputError(f"{p}: {n:,} points exceed input.max_points = {max_points:,} (perceiving them takes "
                         f"~{n * BYTES_PER_POINT / 1e9:.2g} GB); downsample the scan (e.g. a 5 mm voxel "
                         f"grid) or crop it to the room, or raise input.max_points if the memory is there")


def pcd_layout(p: Path, head: str, n: int) -> None:
    data = re.search(r"^DATA\s+(\S+)[^\n]*\n?", head, re.M)
    ints = {}
    for key in ("SIZE", "COUNT"):
        m = re.search(rf"^{key}\s+(.*)$", head, re.M)
        ints[key] = ([int(v) for v in m.group(1).split()]
                     if m and re.fullmatch(r"[\d\s]+", m.group(1)) else None)
    size, count = ints["SIZE"] or [], ints["COUNT"] or [1] * len(ints["SIZE"] or [])
    layout_ok = bool(size) and len(size) == len(count)
    values = sum(count) if layout_ok else 1
    nbytes = sum(a * b for a, b in zip(size, count, strict=True)) if layout_ok else 1
    if data is None:
        raise InputError(f"{p}: PCD header has no DATA line; re-export it as PCD v0.7")
    kind = data.group(1).lower()
    if kind == "binary_compressed":  # uint32 compressed and uncompressed sizes, then the LZF bytes
        with open(p, "rb") as fh:
            fh.seek(data.end())
            sizes = np.frombuffer(fh.read(8), "<u4").astype(np.int64)
        body = p.stat().st_size - data.end() - 8
        # LZF expands a byte at most ~100-fold; Open3D allocates both sizes before it looks at the data
        if (len(sizes) < 2 or sizes[0] > body or sizes[1] > 100 * sizes[0]
                or (layout_ok and sizes[1] != n * nbytes) or n * nbytes > sizes[1]):
            raise InputError(f"{p}: corrupt PCD (the header says {n} points, the compressed data does not "
                             f"hold them); re-export the file")
        return
    check_count(p, data.end(), n, values, None if kind == "ascii" else nbytes, "PCD")




def ascii_values(p: Path, start: int, n: int, width: int, what: str) -> np.ndarray:
    """``[n, width]`` floats: the first ``n`` lines of an ASCII body that starts at byte ``start``, one point
    a line (``nan``/``inf`` kept, for the readers' finite filter). A value that is not a number, or lines
    that do not hold ``n x width`` values, are refused as a corrupt file."""
    with open(p, "rb") as fh:
        fh.seek(start)
        body = fh.read().decode("latin-1").lstrip()
    block = "\n".join(body.split("\n", n)[:n])  # other elements may follow the points
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy warns (and stops) at the first value it cannot parse
            a = np.fromstring(block, dtype=np.float64, sep=" ")
    except (ValueError, DeprecationWarning):
        bad = next((t for t in block.split() if not _is_number(t)), "?")
        raise InputError(f"{p}: corrupt {what} (value {bad[:20]!r} is not a number); re-export the "
                         f"file") from None
    if a.size != n * width:
        raise InputError(f"{p}: corrupt {what} (the header says {n} points of {width} values, the first {n} "
                         f"lines hold {a.size} values); re-export the file")
    return a.reshape(n, width)


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True

"""Input discovery: files, folders of inputs and list files -> input paths (host only, nothing read yet).

A list file (``@inputs.txt``, or any file ending ``.lst`` / ``.list``) names one input per line; blank lines
and ``#`` comments are skipped, relative paths are taken from the list file's folder. A list that names a
missing input is a bad argument (``InputError``, exit 2) whatever ``--keep-going`` says: it is checked before
anything is read or written.
"""
from __future__ import annotations

from pathlib import Path

from fallrisk_jax.errors import InputError

SCENE_EXT = {".json"}
LIST_EXT = {".lst", ".list"}


def _input_ext() -> set[str]:
    from fallrisk_jax.perception import io as fio

    return SCENE_EXT | fio.CLOUD_EXT | fio.MESH_EXT


def is_list_file(item: str) -> bool:
    return item.startswith("@") or Path(item).suffix.lower() in LIST_EXT


def read_list(item: str) -> list[Path]:
    """The inputs a list file names (each must exist)."""
    path = Path(item[1:] if item.startswith("@") else item)
    if not path.is_file():
        raise InputError(f"{path}: no such list file; give a text file with one input path per line")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not a readable list file ({e}); give a UTF-8 text file, one path a line"
                         ) from None
    out: list[Path] = []
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        p = Path(line)
        p = p if p.is_absolute() else path.parent / p
        if not p.exists():
            raise InputError(f"{path}:{n}: {line}: no such file or folder; fix the list (paths are relative "
                             f"to the list file's folder)")
        out.append(p)
    if not out:
        raise InputError(f"{path}: the list names no input; give one input path per line")
    return out


def expand_one(item: str) -> list[Path]:
    """One argument -> its inputs: a file, a folder's inputs (an RGB-D folder is one input), a list file's."""
    if is_list_file(item):
        return [q for p in read_list(item) for q in expand_one(str(p))]
    p = Path(item)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder; check the path")
    if p.is_dir() and not (p / "depth.png").exists():
        ext = _input_ext()
        found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in ext
                       and not q.name.startswith("."))
        found += sorted(q for q in p.iterdir() if q.is_dir() and (q / "depth.png").exists())
        if not found:
            raise InputError(f"{p}: folder holds no scene, scan or RGB-D frame; "
                             f"give files or a folder of them")
        return found
    return [p]


def expand_inputs(items: list[str], failed: list | None = None) -> list[Path]:
    """Arguments -> input paths; with ``failed`` (--keep-going) a missing file or empty folder is logged there
    (a list file's problems are always raised)."""
    out: list[Path] = []
    for it in items:
        try:
            out.extend(expand_one(it))
        except InputError as e:
            if failed is None or is_list_file(it):
                raise
            failed.append({"input": str(it), "error": str(e)})
    return out


def stem(p: Path) -> str:
    """The input's name in ``--out`` (``OUT/<stem>/risk.json``)."""
    return p.stem if p.is_file() else p.name


def check_unique(paths: list[Path]) -> None:
    stems = [stem(p) for p in paths]
    if len(set(stems)) != len(stems):
        seen: set[str] = set()
        dup = next(s for s in stems if s in seen or seen.add(s))
        raise InputError(f"two inputs share a name ({dup!r}); their reports would collide in --out; "
                         f"rename one")

"""Errors that reach the user as one line and exit code 2."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any


class InputError(ValueError):
    """Bad input: the message names the problem and the fix, on one line."""


def _decode_detail(e: ValueError) -> str:
    # json's decoder knows where: "Expecting ',' delimiter at line 3"
    msg, line = getattr(e, "msg", None), getattr(e, "lineno", None)
    return f"{msg} at line {line}" if msg is not None and line is not None else str(e)


def read_parsed(path: str | Path, parse: Callable[[str], Any], fmt: str, *, prefix: str = "",
                missing_fix: str = "check the path", invalid_fix: str = "fix the file") -> Any:
    """``parse(text of path)``, with every way of failing as one ``InputError`` line.

    ``prefix`` names the input (``"config "``, ``"--truth "``); ``fmt`` the format (``"JSON"``, ``"TOML"``).
    A missing file, a folder or an unreadable file, bytes that are not UTF-8 and text the parser refuses
    (json's and tomllib's errors are ValueErrors) each get their own message and the given fix.
    """
    p = Path(path)
    try:
        return parse(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{prefix}{p}: no such file; {missing_fix}") from None
    except IsADirectoryError:
        raise InputError(f"{prefix}{p}: is a folder, not a {fmt} file; {missing_fix}") from None
    except PermissionError:
        raise InputError(f"{prefix}{p}: permission denied; make the file readable") from None
    except UnicodeDecodeError:
        raise InputError(f"{prefix}{p}: not valid {fmt} (not UTF-8 text); {invalid_fix}") from None
    except RecursionError:  # json.loads on '[[[[...' 100000 deep
        raise InputError(f"{prefix}{p}: not valid {fmt} (nested too deeply); {invalid_fix}") from None
    except ValueError as e:
        raise InputError(f"{prefix}{p}: not valid {fmt} ({_decode_detail(e)}); {invalid_fix}") from None

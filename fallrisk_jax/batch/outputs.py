"""The streaming runner's shared outputs: ``OUT/summary.csv`` (one row per object, appended as inputs
finish, rewritten sorted by input at the end) and ``OUT/errors.jsonl`` (one line per failed input).

Both are appended line by line while a run goes (an interrupted run keeps what finished); the final
summary is written atomically (``report.atomic``). Per-input ``risk.json`` files are written atomically by
the runner itself.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from fallrisk_jax.errors import InputError
from fallrisk_jax.report.atomic import write_text_atomic

SUMMARY = "summary.csv"
ERRORS = "errors.jsonl"


def summary_header(labels: list[str]) -> list[str]:
    return ["input", "id", "support"] + [f"p_fall[{f}]" for f in labels] + [f"risk_J[{f}]" for f in labels]


def summary_rows(input_name: str, report: dict, labels: list[str]) -> list[list]:
    """One row per object of a risk.json document, in its order."""
    return [[input_name, o["id"], o["support"]] + [o["p_fall"][f] for f in labels]
            + [o["risk_J"][f] for f in labels] for o in report["objects"]]


def _csv(rows: list[list]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


class Summary:
    """``OUT/summary.csv``: ``add`` appends an input's rows (flushed), ``finish`` rewrites it sorted by input
    (the row order of a run is the order inputs finished in; the file's is the same every run).

    With ``resume`` an existing file is kept (the rows of inputs scored before); its header must match."""

    def __init__(self, out: Path, labels: list[str], resume: bool):
        self.path = Path(out) / SUMMARY
        self.header = summary_header(labels)
        if resume and self.path.is_file():
            with self.path.open(newline="", encoding="utf-8") as f:
                first = next(csv.reader(f), None)
            if first != self.header:
                raise InputError(f"{self.path}: its columns ({', '.join(first or [])}) are not this "
                                 f"run's ({', '.join(self.header)}); --resume with the same --field, "
                                 f"or a new --out")
            self._file = self.path.open("a", encoding="utf-8")
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("w", encoding="utf-8")
            self._file.write(_csv([self.header]))
        self._file.flush()

    def add(self, rows: list[list]) -> None:
        self._file.write(_csv(rows))
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def inputs(self) -> set[str]:
        """The inputs that already have rows (read back from the file)."""
        self._file.flush()
        with self.path.open(newline="", encoding="utf-8") as f:
            return {r[0] for r in list(csv.reader(f))[1:] if r}

    def finish(self, keep: set[str] | None = None) -> Path:
        """Rewrite sorted by input, objects in their risk.json order; an object listed twice (an input scored
        again after an interrupt) keeps its last row. With ``keep``, only those inputs' rows stay."""
        self.close()
        with self.path.open(newline="", encoding="utf-8") as f:
            rows = [r for r in list(csv.reader(f))[1:] if r]
        by_input: dict[str, dict[str, list]] = {}
        for r in rows:
            by_input.setdefault(r[0], {})[r[1]] = r  # dicts keep first-insertion order, last value
        names = sorted(n for n in by_input if keep is None or n in keep)
        return write_text_atomic(self.path, _csv([self.header] + [r for n in names
                                                                  for r in by_input[n].values()]))


class ErrorLog:
    """``OUT/errors.jsonl``: one JSON line per failed input (``{"error", "input"}``), written as it fails.
    A previous run's file is removed when the run starts (its inputs are tried again)."""

    def __init__(self, out: Path):
        self.path = Path(out) / ERRORS
        self.path.unlink(missing_ok=True)
        self.count = 0
        self._file = None

    def add(self, input_name: str, error: str) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("w", encoding="utf-8")
        self._file.write(json.dumps({"input": input_name, "error": error}, sort_keys=True) + "\n")
        self._file.flush()
        self.count += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()

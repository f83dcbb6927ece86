"""Turn the stored MuJoCo truth of a split into a judgments CSV that ``fallrisk fit`` reads.

    PYTHONPATH=. python scripts/truth_to_judgments.py --split dev --field earthquake_0.5g --out OUT
    fallrisk fit OUT/judgments.csv --scenes OUT/scenes --field earthquake:pga_g=0.5 --fit strong_motion_s ...

Each object of each scene of the split (``eval_vs_truth.SPLITS``: dev = oracle_dev + oracle_dev2 00-09) is one
row ``scene,object,p_yes,n_raters`` with ``p_yes`` the simulated P(fall) and ``n_raters`` the number of
trials behind it (from the folder's SUMMARY.md), so the fit weighs each object as a binomial judgment.
``OUT/scenes`` holds links to the split's scene files (the split spans two data folders; nothing is copied).
Last line: one JSON object (rows, scenes, trials per folder).
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_vs_truth import SPLITS, split_files  # noqa: E402


def trials(folder: Path, field: str) -> int:
    """Trials per object of ``field`` from the folder's SUMMARY.md line ``Trials per field: a N, b M``."""
    text = (folder / "SUMMARY.md").read_text()
    m = re.search(rf"Trials per field:.*?\b{re.escape(field)} (\d+)", text)
    if not m:
        raise SystemExit(f"error: {folder / 'SUMMARY.md'} gives no trial count for {field}")
    return int(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", choices=sorted(SPLITS), required=True)
    ap.add_argument("--field", required=True, help="truth field, e.g. earthquake_0.5g or wind_12")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    rows, n_trials = [], {}
    for f in split_files(Path(a.data), a.split):
        folder = f.parent.parent
        n = n_trials.setdefault(folder.name, trials(folder, a.field))
        truth = json.loads((folder / "truth" / f.name).read_text())
        scene = json.loads(f.read_text())["name"]
        link = out / "scenes" / f"{folder.name}_{f.name}"
        if not link.exists():
            link.symlink_to(f.resolve())
        for obj, t in truth["fields"][a.field].items():
            rows.append((scene, obj, t["p_fall"], n))
    with open(out / "judgments.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene", "object", "p_yes", "n_raters"])
        w.writerows(rows)
    print(json.dumps({"rows": len(rows), "scenes": len({r[0] for r in rows}), "trials": n_trials}))


if __name__ == "__main__":
    main()

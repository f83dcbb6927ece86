"""report.html: self-contained, escaped, ranked per field; headless Chromium shows the tables and figure."""
from __future__ import annotations

import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest
from PIL import Image

from fallrisk_jax.errors import InputError
from fallrisk_jax.report.html import entries_from_dir, render_html, write_html_report
from fallrisk_jax.report.risk_json import write_json_atomic

FLAG_RGB = (0xFF, 0xCD, 0xC4)  # tr.flag td background in html.CSS
HEAD_RGB = (0x28, 0x40, 0x5A)  # th background
MARK_RGB = (0, 200, 0)  # the solid test figure


def fake_report(ids, p_fall, risk_j, field="wind", scan=False, flag=0.2):
    objs = [{"id": i, "kind": "cup", "shape": "cylinder", "support": "support_1", "mass_kg": 0.3,
             "p_fall": {field: p}, "risk_J": {field: r}, "p_topple": {field: p},
             "flagged": {field: p >= flag}}
            for i, p, r in zip(ids, p_fall, risk_j, strict=True)]
    scene = {"name": "room<1>", "source": "x.ply", "n_objects": len(objs), "furniture": [],
             "supports": [{"id": "support_1", "height_above_floor": 0.74, "area_m2": 1.2, "seen": True,
                           "owner": "furniture_0"},
                          {"id": "support_2", "height_above_floor": 1.5, "area_m2": 0.3, "seen": False,
                           "owner": "furniture_0"}]}
    if scan:
        scene["floor"] = {"visible": True}
    return {"scene": scene, "params": {}, "config": {"fields": [field], "risk": {"flag_p_fall": flag}},
            "objects": objs}


class Cells(HTMLParser):
    """The text of each <td> of each ranked table, by field."""

    def __init__(self):
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.cur = None
        self.cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and a.get("class") == "ranked":
            self.cur = self.tables.setdefault(a["data-field"], [])
        elif tag == "tr" and self.cur is not None:
            self.cur.append([])
        elif tag == "td" and self.cur is not None:
            self.cell = ""

    def handle_endtag(self, tag):
        if tag == "td" and self.cell is not None:
            self.cur[-1].append(self.cell.strip())
            self.cell = None
        elif tag == "table":
            self.cur = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell += data


def test_ranked_per_field_escaped_and_self_contained(tmp_path):
    rng = np.random.default_rng(3)
    ids = [f"obj_{k}" for k in range(9)] + ['<script>alert("x")</script>']
    p = rng.uniform(0, 1, 10)
    r = rng.lognormal(0, 2, 10)
    rep = fake_report(ids, p, r, scan=True)
    rep["config"]["fields"] = ["wind", "human"]
    for o, q in zip(rep["objects"], rng.uniform(0, 1, 10), strict=True):
        o["p_fall"]["human"], o["risk_J"]["human"], o["flagged"]["human"] = q, 10 * q, q >= 0.2
    page = render_html([("batch/in<put>", rep, None)])
    assert "<script" not in page and "&lt;script&gt;" in page
    assert "room&lt;1&gt;" in page and "in&lt;put&gt;" in page
    assert not re.search(r"(src|href)=\"(?!data:|#)", page), "only data: URIs and in-page anchors"
    assert "<link" not in page and "@import" not in page
    cells = Cells()
    cells.feed(page)
    assert set(cells.tables) == {"wind", "human"}
    for f, rows in cells.tables.items():
        rows = [x for x in rows if x]  # the header row has no <td>
        want = sorted(rep["objects"], key=lambda o, f=f: -o["risk_J"][f])
        assert [x[1] for x in rows] == [o["id"] for o in want]
        assert [x[0] for x in rows] == [str(k) for k in range(1, 11)]
        assert [float(x[5]) for x in rows] == pytest.approx([o["p_fall"][f] for o in want], abs=6e-4)
        assert [bool(x[7]) for x in rows] == [o["flagged"][f] for o in want]
    assert "Supports found in the scan" in page and "no (inferred)" in page
    # not a scan: no supports block
    assert "Supports found" not in render_html([("a", fake_report(ids, p, r), None)])
    with pytest.raises(InputError):
        render_html([])


def test_nothing_flagged_is_said(tmp_path):
    rep = fake_report(["a", "b"], [0.01, 0.0], [4e-5, 0.0])
    assert "Nothing flagged" in render_html([("quiet", rep, None)])
    rep = fake_report(["a", "b"], [0.5, 0.0], [2.0, 0.0])
    assert "Nothing flagged" not in render_html([("busy", rep, None)])


def test_batch_from_out_dir_embeds_figures(tmp_path):
    for k, name in enumerate(["kitchen", "office"]):
        d = tmp_path / name
        write_json_atomic(d / "risk.json", fake_report([f"{name}_{j}" for j in range(3)], [0.5 * k, 0, 0],
                                                       [1.0, 0.1, 0.0]))
        Image.new("RGB", (40, 20), MARK_RGB).save(d / "risk_top.png")
    entries = entries_from_dir(tmp_path)
    assert [e[0] for e in entries] == ["kitchen", "office"]
    path = write_html_report(tmp_path, entries)
    page = path.read_text()
    assert page.count("data:image/png;base64,") == 2
    assert 'href="#input-0"' in page and 'id="input-1"' in page  # the index links to each input
    assert path.stat().st_mode & 0o044  # readable by others, unlike mkstemp's default
    with pytest.raises(InputError, match="no risk.json"):
        entries_from_dir(tmp_path / "kitchen" / "nothing")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in a 1-d mask: [(start, length)]."""
    m = np.r_[False, mask, False].astype(int)
    d = np.diff(m)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), (ends - starts).tolist(), strict=True))


def _near(img: np.ndarray, rgb, tol=6) -> np.ndarray:
    return (np.abs(img.astype(int) - np.array(rgb)) <= tol).all(axis=-1)


def test_chromium_screenshot_shows_rows_and_figure(tmp_path):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("headless Chromium is absent: run `make browser` (Debian's chromium package)")
    # 8 objects ranked by risk; flagged (p >= 0.2) at ranks 1, 3 and 6, never adjacent
    risk = [8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0]
    p = [0.9, 0.1, 0.5, 0.0, 0.05, 0.3, 0.0, 0.1]
    d = tmp_path / "in"
    d.mkdir()
    Image.new("RGB", (300, 150), MARK_RGB).save(d / "risk_top.png")
    page = write_html_report(tmp_path, [("screenshot", fake_report([f"o{k}" for k in range(8)], p, risk), d)])
    shot = tmp_path / "shot.png"
    proc = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           "--force-device-scale-factor=1", "--window-size=1000,1200", f"--screenshot={shot}",
                           page.as_uri()], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert shot.exists(), proc.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.std() > 10, "blank screenshot"
    flag = _near(img, FLAG_RGB)
    cols = np.flatnonzero(flag.any(axis=0))
    assert len(cols) > 200, "flagged rows span the table's width"
    # a column through the table crosses exactly 3 flagged rows of similar height, separated by other rows
    x = int(np.median(cols))
    runs = _runs(flag[:, x])
    assert len(runs) == 3, runs
    heights = [h for _, h in runs]
    assert min(heights) >= 12 and max(heights) - min(heights) <= 2, heights
    gaps = np.diff([s for s, _ in runs])
    assert gaps[1] == pytest.approx(1.5 * gaps[0], rel=0.1), "ranks 1, 3, 6: row pitch 2 then 3"
    # rows mostly of the header colour (its white text covers the rest)
    band = _near(img, HEAD_RGB)[:, cols.min():cols.max() + 1].mean(axis=1) > 0.3
    head = [r for r in _runs(band) if r[1] >= 12]  # (h2's underline is 2 px)
    assert len(head) == 1 and head[0][0] < runs[0][0], f"one header row, above the rows: {head}"
    # the embedded figure: a 300 x 150 solid block
    mark = _near(img, MARK_RGB, tol=2)
    assert mark.sum() == pytest.approx(300 * 150, rel=0.02)
    ys, xs = np.nonzero(mark)
    assert ys.min() > runs[-1][0], "the figure comes after the table"
    assert (xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) == (300, 150)


@pytest.mark.slow
def test_real_batch_from_the_score_command(tmp_path):
    """What `fallrisk score` writes (risk.json of build_report, the PNGs) renders: one section per input."""
    import json

    from fallrisk_jax.cli import main
    from tests.helpers import cup, scene_dict

    (tmp_path / "in").mkdir()
    for name, objs in (("kitchen", [cup("edge_cup", (0.57, 0.0)), cup("mid_cup", (0.0, 0.0))]),
                       ("office", [cup("mug", (0.1, 0.2))])):
        (tmp_path / "in" / f"{name}.json").write_text(json.dumps(scene_dict(objs, name=name)))
    out = tmp_path / "out"
    assert main(["score", str(tmp_path / "in"), "--out", str(out), "--field", "wind", "--figures",
                 "--quiet"]) == 0
    path = write_html_report(out, entries_from_dir(out))
    page = path.read_text()
    cells = Cells()
    cells.feed(page)
    ids = [r[1] for r in cells.tables["wind"] if r]
    assert sorted(ids) == ["edge_cup", "mid_cup", "mug"]  # both inputs' wind tables
    assert page.count("<section") == 2 and page.count("data:image/png;base64,") >= 2
    rep = json.loads((out / "kitchen" / "risk.json").read_text())
    want = max(rep["objects"], key=lambda o: o["risk_J"]["wind"])["id"]
    kitchen = page[page.index('id="input-0"'):page.index('id="input-1"')]
    first_row = re.search(r'<tr class="[^"]+"><td class="num">1</td><td>([^<]+)</td>', kitchen)
    assert first_row and first_row.group(1) == want

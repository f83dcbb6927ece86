"""Streaming many inputs (``fallrisk score --stream``, ``fallrisk_jax.batch``): each risk.json is
byte-identical to scoring that input alone, whatever the chunk size (a bucket's padding, batch-mates, the
pool and the batch size leave the bytes alone: the engine's sums have a fixed order, ``engine.ordered``);
--keep-going logs bad inputs (errors.jsonl, exit 3); --resume scores only what is missing; summary.csv holds
each object's numbers; list files; bad flags are one error line with nothing written; the persistent
compilation cache (bytes equal with and without it); a Dask LocalCluster gives the same bytes."""
import csv
import json
import os
import subprocess
import sys

import pytest

from fallrisk_jax.batch import buckets
from fallrisk_jax.batch.outputs import Summary
from fallrisk_jax.cli import main
from fallrisk_jax.scene.device import Shapes

from .conftest import ROOT, persistent_cache
from .helpers import TABLE, ball, box, cup, scene_dict, write_scenes

# three sizes of grid and object table (two buckets), five inputs
SCENES = {
    "a": scene_dict([cup("c", (0.55, 0.35))]),
    "b": scene_dict([cup("c", (0.0, 0.0)), cup("d", (0.3, 0.1), h=0.25, r=0.03)]),
    "c": scene_dict([box("bx", (0.1, 0.1, 0.3), (-0.5, 0.3)), ball("bl", (0.2, -0.2), r=0.05),
                     cup("e", (0.58, -0.3))], room={"size": [4.0, 3.0]}),
    "d": scene_dict([cup("f", (0.4, -0.2), h=0.3, r=0.03), box("g", (0.2, 0.1, 0.05), (-0.3, 0.0))]),
    "e": scene_dict([ball("h", (0.5, 0.3), r=0.08)], room={"size": [3.5, 3.2]}),
}
FIELDS = "earthquake,wind"


@pytest.fixture(scope="module", autouse=True)
def _compile_cache(compile_cache_dir):
    """The persistent compilation cache on for the module: the Dask workers (new processes) load the chunk
    programs that the in-process streams before them compiled (``conftest.persistent_cache``)."""
    with persistent_cache(compile_cache_dir):
        yield


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    inp = tmp_path_factory.mktemp("in")
    write_scenes(inp, SCENES)
    return inp


@pytest.fixture(scope="module")
def alone(inputs, tmp_path_factory):
    """Each input scored alone (its own padded shape, the plain path)."""
    out = tmp_path_factory.mktemp("alone")
    for k in SCENES:
        assert main(["score", str(inputs / f"{k}.json"), "--out", str(out / k), "--field", FIELDS,
                     "--quiet"]) == 0
    return {k: (out / k / "risk.json").read_bytes() for k in SCENES}


def _stream(src, out, *extra):
    return main(["score", *map(str, src if isinstance(src, list) else [src]), "--out", str(out),
                 "--field", FIELDS, "--quiet", "--stream", *extra])


def _summary(out):
    with (out / "summary.csv").open(newline="") as f:
        return list(csv.reader(f))


def test_bucket_is_at_least_the_scene_and_few_sizes():
    seen = set()
    for k in range(1, 40):
        for g in range(8, 400, 8):
            own = Shapes(K=k, Ns=k % 13 + 1, P=4 + k % 5, Q=2 * k, grid=(g, 400 - g + 8, 56))
            b = buckets.bucket(own, 8)
            assert b.K >= own.K and b.Ns >= own.Ns and b.P >= own.P and b.Q >= own.Q
            assert all(x >= y and x % 8 == 0 and x <= 1.5 * y + 8
                       for x, y in zip(b.grid, own.grid, strict=True))
            seen.add(b.grid[0])
    assert sorted(seen) == [8, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512]  # 50 sizes -> 12


def test_stream_gives_the_bytes_of_scoring_each_alone(inputs, alone, tmp_path):
    # chunks of 5 (8 asked, 5 inputs) with padding copies, in-process host work: a batch of 4 or more was
    # where XLA's own reduction order used to move a float32 value by one ulp
    assert _stream(inputs, tmp_path / "s", "--batch-size", "8", "--jobs", "0") == 0
    for k in SCENES:
        assert (tmp_path / "s" / k / "risk.json").read_bytes() == alone[k], k
    rows = _summary(tmp_path / "s")
    assert rows[0] == ["input", "id", "support", "p_fall[earthquake]", "p_fall[wind]", "risk_J[earthquake]",
                       "risk_J[wind]"]
    want = []
    for k in sorted(SCENES):
        for o in json.loads(alone[k])["objects"]:
            want.append([str(inputs / f"{k}.json"), o["id"], o["support"]]
                        + [str(o[q][f]) for q in ("p_fall", "risk_J") for f in ("earthquake", "wind")])
    assert rows[1:] == want
    assert not (tmp_path / "s" / "errors.jsonl").exists()


def test_process_pool_gives_the_same_numbers(inputs, alone, tmp_path):
    assert _stream(inputs, tmp_path / "p", "--batch-size", "2", "--jobs", "1", "--pool", "process") == 0
    for k in SCENES:
        assert (tmp_path / "p" / k / "risk.json").read_bytes() == alone[k], k


def test_keep_going_logs_broken_inputs_and_resume_scores_only_the_missing(inputs, alone, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for k in SCENES:
        (src / f"{k}.json").write_bytes((inputs / f"{k}.json").read_bytes())
    (src / "bad.json").write_text("{not json")
    (src / "empty.json").write_text(json.dumps(scene_dict([])))
    (src / "ghost.json").write_text(json.dumps(scene_dict([cup("z", (0.0, 0.0), support="nowhere")])))
    out = tmp_path / "o"
    assert _stream(src, out, "--batch-size", "2", "--jobs", "0") == 2  # no --keep-going: the first failure
    assert _stream(src, out, "--batch-size", "2", "--jobs", "0", "--keep-going") == 3
    errors = [json.loads(x) for x in (out / "errors.jsonl").read_text().splitlines()]
    broken = sorted(str(src / f"{n}.json") for n in ("bad", "empty", "ghost"))
    assert sorted(e["input"] for e in errors) == broken
    assert all(e["error"] and "\n" not in e["error"] for e in errors)
    assert sorted(p.parent.name for p in out.glob("*/risk.json")) == sorted(SCENES)
    for k in SCENES:  # (the inputs' copies: the same objects, "source" names the copy)
        got = json.loads((out / k / "risk.json").read_text())["objects"]
        assert got == json.loads(alone[k])["objects"], k
    first = _summary(out)
    reports = {k: (out / k / "risk.json").read_bytes() for k in SCENES}
    # an interrupted run: two reports missing
    for k in ("b", "d"):
        (out / k / "risk.json").unlink()
    kept = {k: (out / k / "risk.json").stat().st_mtime_ns for k in SCENES if k not in ("b", "d")}
    assert _stream(src, out, "--batch-size", "2", "--jobs", "0", "--keep-going", "--resume") == 3
    assert {k: (out / k / "risk.json").stat().st_mtime_ns for k in kept} == kept  # not rescored
    assert {k: (out / k / "risk.json").read_bytes() for k in SCENES} == reports
    assert _summary(out) == first  # the rescored inputs' rows replace their old ones, once each
    assert len((out / "errors.jsonl").read_text().splitlines()) == 3  # the broken ones are tried again
    # every input there: nothing to score, exit 0 once the broken ones are gone
    for n in ("bad", "empty", "ghost"):
        (src / f"{n}.json").unlink()
    assert _stream(src, out, "--resume") == 0 and not (out / "errors.jsonl").exists()
    assert _summary(out) == first


def test_list_file_relative_paths_and_missing_entries(inputs, alone, tmp_path, capsys):
    lst = inputs / "some.lst"
    lst.write_text("# two of them\na.json\n\ne.json\n")
    assert _stream(f"@{lst}", tmp_path / "l", "--jobs", "1") == 0  # a thread pool
    assert sorted(p.parent.name for p in (tmp_path / "l").glob("*/risk.json")) == ["a", "e"]
    assert (tmp_path / "l" / "e" / "risk.json").read_bytes() == alone["e"]
    capsys.readouterr()
    bad = tmp_path / "bad.lst"
    bad.write_text(f"{inputs / 'a.json'}\nnot_there.json\n")
    for extra in ([], ["--keep-going"]):
        assert _stream(bad, tmp_path / "m", *extra) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and "bad.lst:2: not_there.json" in err and len(err.splitlines()) == 1
        assert not (tmp_path / "m").exists()


@pytest.mark.parametrize("flags,needle", [
    (["--batch-size", "0"], "--batch-size 0"),
    (["--jobs", "-1"], "--jobs -1"),
    (["--batch-size", "x"], "invalid int value"),
    (["--scheduler", "local:zero"], "local:N"),
    (["--scheduler", "nowhere:8786"], "scheduler address"),
])
def test_bad_stream_flags_are_one_line_nothing_written(inputs, tmp_path, capsys, flags, needle):
    if flags[0] == "--scheduler":
        pytest.importorskip("distributed")
    assert _stream(inputs, tmp_path / "o", *flags) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and needle in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_summary_keeps_the_last_rows_of_an_input_scored_twice(tmp_path):
    s = Summary(tmp_path, ["wind"], resume=False)
    s.add([["b.json", "x", "t", 0.5, 1.0], ["b.json", "y", "t", 0.1, 0.2]])
    s.add([["a.json", "z", "floor", 0.0, 0.0]])
    s.add([["b.json", "x", "t", 0.5, 1.0], ["b.json", "y", "t", 0.1, 0.2]])  # rescored after an interrupt
    s.finish()
    assert _summary(tmp_path) == [["input", "id", "support", "p_fall[wind]", "risk_J[wind]"],
                                  ["a.json", "z", "floor", "0.0", "0.0"], ["b.json", "x", "t", "0.5", "1.0"],
                                  ["b.json", "y", "t", "0.1", "0.2"]]
    with pytest.raises(Exception, match="--resume with the same --field"):
        Summary(tmp_path, ["earthquake"], resume=True)


def test_cache_folder_from_the_environment(monkeypatch, tmp_path):
    from fallrisk_jax.batch import cache

    monkeypatch.setenv(cache.ENV, "off")
    assert cache.cache_dir() is None
    monkeypatch.delenv(cache.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache.cache_dir() == tmp_path / "fallrisk_jax" / "jax"
    monkeypatch.setenv(cache.ENV, str(tmp_path / "c"))
    assert cache.cache_dir() == tmp_path / "c"


@pytest.mark.slow
def test_persistent_cache_is_written_and_no_cache_skips_it(inputs, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "FALLRISK_JAX_CACHE_DIR": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "fallrisk_jax.cli", "score", str(inputs / "a.json"), "--field", "wind",
           "--quiet"]
    subprocess.run(cmd + ["--out", str(tmp_path / "o1"), "--no-cache"], env=env, check=True,
                   capture_output=True)
    assert not (tmp_path / "cache").exists()
    subprocess.run(cmd + ["--out", str(tmp_path / "o2")], env=env, check=True, capture_output=True)
    assert any((tmp_path / "cache").iterdir())
    assert (tmp_path / "o1" / "risk.json").read_bytes() == (tmp_path / "o2" / "risk.json").read_bytes()


@pytest.mark.slow
def test_dask_local_cluster_gives_the_numbers_of_a_plain_run(inputs, alone, tmp_path):
    distributed = pytest.importorskip("distributed", reason="Dask distributed not installed (extra: cluster)")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert _stream(inputs, tmp_path / "d", "--batch-size", "2",
                       "--scheduler", cluster.scheduler_address) == 0
    for k in SCENES:
        assert (tmp_path / "d" / k / "risk.json").read_bytes() == alone[k], k
    assert [r[0] for r in _summary(tmp_path / "d")[1:]] == [str(inputs / f"{k}.json") for k in sorted(SCENES)
                                                            for _ in SCENES[k]["objects"]]


def test_inputs_with_one_key_stack_into_one_chunk(tmp_path):
    """Two rooms alike but for their furniture's solid count (11 and 17: buckets 16 and 32): the scoring
    program reads the solids (the wind's shelter rays), so the solids' count is part of the key; inputs with
    one key have equal arrays and stack (``scene.device.stack_codes``), as the runner stacks a chunk."""
    import jax
    import numpy as np

    from fallrisk_jax.batch.host import Settings, prepare
    from fallrisk_jax.scene.device import stack_codes

    def room(n_boards):
        shelf = {"name": "shelf", "type": "shelf", "pos": [1.2, 1.0], "size": [0.8, 0.3, 1.8],
                 "boards": [0.05 + 0.2 * i for i in range(n_boards)]}
        return scene_dict([cup("c", (0.55, 0.35))], furniture=[TABLE, shelf], room={"size": [4.0, 3.0]})

    write_scenes(tmp_path, {"few": room(2), "few2": room(3), "many": room(8)})
    prep = {k: prepare(str(tmp_path / f"{k}.json"), Settings()) for k in ("few", "few2", "many")}
    shapes = {k: [np.shape(x) for x in jax.tree_util.tree_leaves(p.host.solids)] for k, p in prep.items()}
    assert shapes["few"] != shapes["many"]
    assert prep["few"].key != prep["many"].key
    assert prep["few"].key == prep["few2"].key and shapes["few"] == shapes["few2"]
    assert stack_codes([prep["few"].host, prep["few2"].host]).solids.kind.shape[0] == 2


def test_earthquake_and_wind_never_read_the_grids():
    """The runner scores fields that never read the voxel grids without painting any
    (``engine.pipeline.GRIDLESS_FIELDS``, ``scene.device.stack_tables``: one empty cell a scene; the bytes
    against scoring alone: ``test_stream_gives_the_bytes_of_scoring_each_alone``): their numbers are bit for
    bit the same when the grids are replaced by noise; any other field reads the grids."""
    import jax
    import numpy as np

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import GRIDLESS_FIELDS, reads_grid, score_jit
    from fallrisk_jax.scene.device import build_scene
    from fallrisk_jax.scene.spec import parse_scene

    from .helpers import SHAPES

    cfg = load_config(None, {})
    shelf = {"name": "shelf", "type": "shelf", "pos": [1.2, 1.0], "size": [0.8, 0.3, 1.8],
             "boards": [0.05, 0.6, 1.2]}
    d = scene_dict([box("bx", (0.1, 0.1, 0.3), (-0.5, 0.3)), cup("c", (0.5, -0.3)),
                    cup("s", (0.1, 0.0), support="shelf/1")], furniture=[TABLE, shelf],
                   room={"size": [4.0, 3.0]})
    scene = build_scene(parse_scene(d), cfg, SHAPES)
    assert int(np.sum(np.asarray(scene.grid.occupancy))) > 0
    rng = np.random.default_rng(0)
    shape = scene.grid.labels.shape
    noisy = scene._replace(grid=scene.grid._replace(
        occupancy=jax.numpy.asarray(rng.integers(0, 2, shape), scene.grid.occupancy.dtype),
        labels=jax.numpy.asarray(rng.integers(-1, 12, shape), scene.grid.labels.dtype)))
    fields = tuple(sorted(GRIDLESS_FIELDS))
    params = init_params(cfg)
    want, got = (jax.device_get(score_jit(s, params, cfg, fields)) for s in (scene, noisy))
    for f in fields:
        for name, a, b in zip(want[f]._fields, want[f], got[f], strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"{f}.{name}")
    assert float(np.max(want["wind"].p_fall[:3])) > 0
    assert not reads_grid(fields) and reads_grid(("earthquake", "human"))


def test_without_grids_one_chunk_takes_any_solid_count(tmp_path):
    """With no field reading the grids (earthquake, wind) the key leaves out the grid and the solids' count
    (``buckets.score_key``): the rooms of ``test_inputs_with_one_key_stack_into_one_chunk`` (11 and 23
    solids, buckets 16 and 32; grids of two sizes) share a chunk, whose solids are padded to its largest
    count (``scene.device.stack_tables``) with exactly the rows ``host_scene`` pads a larger bucket with."""
    import jax
    import numpy as np

    from fallrisk_jax.batch.host import Settings, config_of, prepare
    from fallrisk_jax.scene.device import host_scene, needed_shapes, stack_tables

    def room(n_boards, size):
        shelf = {"name": "shelf", "type": "shelf", "pos": [1.2, 1.0], "size": [0.8, 0.3, 1.8],
                 "boards": [0.05 + 0.2 * i for i in range(n_boards)]}
        return scene_dict([cup("c", (0.55, 0.35))], furniture=[TABLE, shelf], room={"size": size})

    write_scenes(tmp_path, {"few": room(2, [4.0, 3.0]), "many": room(8, [6.0, 3.0])})
    st = Settings(grid=False)
    cfg = config_of(st)
    few, many = (prepare(str(tmp_path / f"{k}.json"), st) for k in ("few", "many"))
    assert few.host.dims != many.host.dims and len(few.host.solids.valid) < len(many.host.solids.valid)
    assert few.key == many.key
    scene = jax.device_get(stack_tables([few.host, many.host]))
    Q = len(many.host.solids.valid)
    wide = host_scene(few.spec, cfg, buckets.bucket(needed_shapes(few.spec, cfg), cfg.grid.round_cells)
                      ._replace(Q=Q), raster=False)
    for name, got, want in zip(wide.solids._fields, scene.solids, wide.solids, strict=True):
        assert got.shape[1:] == want.shape and got.dtype == want.dtype, name
        np.testing.assert_array_equal(got[0], want, err_msg=name)
        np.testing.assert_array_equal(got[1], many.host.solids[wide.solids._fields.index(name)], err_msg=name)
    for got, want in zip(scene.objects, few.host.objects, strict=True):
        np.testing.assert_array_equal(got[0], want)

"""The streaming runner: many inputs -> per-input ``risk.json`` and summary rows, in bounded memory. Host work
(parsing, perception, padding: ``batch.host.prepare``) and writing runs in a pool beside the device (threads
by default: on 2 cores, 96 warm rooms took 9.7 s with one thread, 10.9 s inline and 21.8 s with one spawned
process, whose start and pickling cost more than it saved; ``--pool process`` for many cores or heavy
perception); each prepared input joins the bucket of its padded shape (``batch.buckets``), and a bucket that
holds ``batch_size`` inputs is scored in one program, a bucket's last, partial chunk filled with copies of
its first scene, so every bucket compiles one program. When no field reads the voxel grids (earthquake and
wind: ``engine.pipeline.reads_grid``) none is painted: the chunk's tables are stacked
(``scene.device.stack_tables``) and scored by ``score_batch``, and the grid's size is no part of the
bucket (10 buckets of 1,000 dev rooms became 5 programs, and the painting was a fifth of the host's time).
Otherwise the chunk is painted into one grid buffer (``scene.device.stack_codes``) and scored by
``engine.pipeline.score_stacked``, which computes the grids only where the fields read them (with several
devices the stacked scenes go to ``score_batch``, sharded). While the device
scores one chunk the host writes the previous one, and at most a few chunks of inputs are in memory at any
time, however many inputs there are. Each input's ``risk.json`` is byte-identical to scoring it alone,
whatever the batch size (padding is masked, and the engine's sums run in a fixed order,
``engine.ordered``; ``tests/test_batch.py``, ``tests/test_ordered.py``, ``scripts/bench_stream.py``).

The runner calls back ``on_done(input, rows)`` and ``on_fail(input, error)``; the CLI appends these to
``OUT/summary.csv`` and ``OUT/errors.jsonl`` (``batch.outputs``), a Dask worker returns them to its client
(``batch.cluster``).
"""
from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, wait
from dataclasses import dataclass
from pathlib import Path

from fallrisk_jax.batch.discover import stem
from fallrisk_jax.batch.host import Failed, Prepared, Settings, prepare, prepare_many
from fallrisk_jax.errors import InputError

PER_TASK = 4  # inputs per pool task (fewer round trips)


def default_jobs() -> int:
    """Host workers: one per core beside the main process (at least 1, at most 8)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    return max(1, min(8, n - 1))


@dataclass(frozen=True)
class Options:
    out: str
    field: str = "all"
    config: str | None = None
    sets: tuple[tuple[str, str], ...] = ()
    params: str | None = None
    batch_size: int = 32
    jobs: int = 0  # host workers; 0: host work in this process
    pool: str = "thread"  # or "process" (spawned); on 2 cores threads measured faster (bench_stream.py)
    resume: bool = False
    keep_going: bool = False
    figures: bool = False
    progress: bool = False
    no_cache: bool = False  # (Dask workers) leave the persistent compilation cache off

    def settings(self, grid: bool = True) -> Settings:
        return Settings(self.config, self.sets, keep_cloud=self.figures, grid=grid)


def target(out: str | Path, path: str | Path) -> Path:
    """Where an input's report goes: ``OUT/<stem>/risk.json``."""
    return Path(out) / stem(Path(path)) / "risk.json"


def todo(paths: list[Path], opts: Options) -> list[Path]:
    """The inputs to score: with ``resume``, those without a ``risk.json`` yet."""
    return [p for p in paths if not (opts.resume and target(opts.out, p).is_file())]


def _pool(opts: Options) -> Executor | None:
    if opts.jobs <= 0:
        return None
    if opts.pool == "thread":
        from concurrent.futures import ThreadPoolExecutor

        return ThreadPoolExecutor(opts.jobs)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from fallrisk_jax.batch.host import init_worker

    return ProcessPoolExecutor(opts.jobs, mp_context=mp.get_context("spawn"), initializer=init_worker)


def _prepared(paths: list[Path], settings: Settings, pool: Executor | None, window: int
              ) -> Iterator[Prepared | Failed]:
    """Each input prepared (in the pool when there is one, at most ``window`` inputs in flight), in the
    order they finish."""
    if pool is None:
        for p in paths:
            yield prepare(str(p), settings)
        return
    tasks = [[str(p) for p in paths[i:i + PER_TASK]] for i in range(0, len(paths), PER_TASK)]
    queue = iter(tasks)
    running: set = set()
    while True:
        while len(running) * PER_TASK < window:
            t = next(queue, None)
            if t is None:
                break
            running.add(pool.submit(prepare_many, t, settings))
        if not running:
            return
        finished, running = wait(running, return_when=FIRST_COMPLETED)
        for f in finished:
            yield from f.result()


class Scorer:
    """Stacks one bucket's chunk, scores every variant (async on the device), then collects host results."""

    def __init__(self, vs, batch_size: int):
        from fallrisk_jax.engine.pipeline import reads_grid

        self.vs = vs
        self.batch_size = batch_size
        self.human = [v for v in vs if "human" in v.fields]
        self.grid = any(reads_grid(v.fields) for v in vs)  # else no grid is painted (stack_tables)

    def dispatch(self, items: list[Prepared], on_fail: Callable[[str, str], None]):
        import jax

        from fallrisk_jax.batch.host import one_line
        from fallrisk_jax.engine.fields import get_field
        from fallrisk_jax.engine.pipeline import score_batch, score_stacked
        from fallrisk_jax.scene.device import stack_codes, stack_tables, stack_to_device, to_device

        kept = []
        for it in items:
            try:
                if self.human:  # the walkable-floor check needs the scene's occupancy
                    sc = to_device(it.host)
                    for v in self.human:
                        _check_walkable(it.spec, sc, v.cfg)
            except Exception as e:  # noqa: BLE001 - that input's failure
                on_fail(it.path, one_line(e))
                continue
            kept.append(it)
        if not kept:
            return None
        hosts = [it.host for it in kept]
        hosts += [hosts[0]] * (self.batch_size - len(hosts))  # one program a bucket
        if not self.grid:  # no field reads the grids: the tables alone (sharded over several devices)
            stacked = stack_tables(hosts)
            return kept, [score_batch(stacked, v.params, v.cfg, tuple(v.fields)) for v in self.vs]
        if len(jax.devices()) == 1:  # the grids computed inside the scoring program, where they are read
            stacked = stack_codes(hosts)
            for v in self.vs:
                for f in v.fields:
                    get_field(f)  # plugin fields registered before tracing
            return kept, [score_stacked(stacked, v.params, v.cfg, tuple(v.fields)) for v in self.vs]
        stacked = stack_to_device(hosts)  # several devices: sharded over them
        return kept, [score_batch(stacked, v.params, v.cfg, v.fields) for v in self.vs]

    def collect(self, pending) -> list[tuple[Prepared, dict]]:
        import jax

        from fallrisk_jax.engine.risk import FieldRisk

        kept, device = pending
        host = jax.device_get(device)
        out = []
        for i, it in enumerate(kept):
            res: dict = {}
            for v, batch in zip(self.vs, host, strict=True):
                for f, lab in zip(v.fields, v.labels, strict=True):
                    res[lab] = FieldRisk(*(x[i] for x in batch[f]))
            out.append((it, res))
        return out


def _check_walkable(spec, scene, cfg) -> None:
    from fallrisk_jax.human.field import check_walkable

    try:
        check_walkable(scene, cfg)
    except InputError as e:
        raise InputError(f"{spec.name}: {e}".replace(f"{spec.name}: the scene: ", f"{spec.name}: ")) from None


def _write(it: Prepared, res: dict, params, cfg, out: str, figures: bool) -> list[list]:
    """Write one input's ``risk.json`` (and figures); its summary rows."""
    from fallrisk_jax.batch.outputs import summary_rows
    from fallrisk_jax.report.risk_json import build_report, write_json_atomic

    folder = target(out, it.path).parent
    report = build_report(it.spec, res, params, cfg, it.seg)
    write_json_atomic(folder / "risk.json", report, digits=None)  # build_report rounded it already
    labels = list(res)
    if figures:
        from fallrisk_jax.cli import _figures

        _figures(folder, it.spec, report, labels, it.cloud, it.seg, res, cfg, params)
    return summary_rows(it.path, report, labels)


def write_many(pairs: list[tuple[Prepared, dict]], params, cfg, out: str, figures: bool
               ) -> list[tuple[str, list]]:
    """A pool task: write a scored chunk's reports; ``[(input, summary rows)]``."""
    return [(it.path, _write(it, res, params, cfg, out, figures)) for it, res in pairs]


def run_stream(paths: list[Path], opts: Options, on_done: Callable[[str, list], None],
               on_fail: Callable[[str, str], None], on_tick: Callable[[int], None] | None = None) -> int:
    """Score ``paths`` (already filtered by ``todo``); returns how many were scored. Without
    ``opts.keep_going`` the first failure raises ``InputError`` (what was written before it stays)."""
    import jax

    from fallrisk_jax.commands.fieldspec import parse_fields, variants

    vs = variants(parse_fields(opts.field), opts.config, dict(opts.sets), opts.params)
    tick = on_tick or (lambda n: None)
    scored = 0

    def fail(path: str, error: str) -> None:
        if not opts.keep_going:
            raise InputError(error if error.startswith(str(path)) else f"{path}: {error}")
        on_fail(path, error)
        tick(1)

    if not paths:
        return 0
    B = max(1, min(opts.batch_size, len(paths)))
    scorer = Scorer(vs, B)
    pool = _pool(opts)
    buckets: dict[tuple, list[Prepared]] = {}
    pending = None

    params, cfg = jax.device_get(vs[0].params), vs[0].cfg
    writes: set = set()  # chunks being written by the pool

    def written(done) -> None:
        nonlocal scored
        for path, rows in done:
            on_done(path, rows)
            scored += 1
            tick(1)

    def drain(block: bool) -> None:
        nonlocal writes
        if not writes:
            return
        finished, writes = wait(writes, timeout=None if block else 0, return_when=FIRST_COMPLETED)
        for f in finished:
            written(f.result())

    def finish(p) -> None:
        pairs = scorer.collect(p)
        if pool is None or (opts.figures and opts.pool == "thread"):  # pyplot is not thread-safe
            written(write_many(pairs, params, cfg, opts.out, opts.figures))
            return
        writes.add(pool.submit(write_many, pairs, params, cfg, opts.out, opts.figures))
        drain(block=len(writes) > 2)

    def launch(items: list[Prepared]) -> None:
        nonlocal pending
        new = scorer.dispatch(items, fail)
        if pending is not None:
            finish(pending)
        pending = new

    try:
        window = 2 * B + 2 * PER_TASK * max(1, opts.jobs)
        for r in _prepared(paths, opts.settings(scorer.grid), pool, window=window):
            if isinstance(r, Failed):
                fail(r.path, r.error)
                continue
            for w in r.warnings:
                print(f"warning: {Path(r.path).name}: {w}", file=sys.stderr)
            group = buckets.setdefault(r.key, [])
            group.append(r)
            if len(group) == B:
                launch(buckets.pop(r.key))
        for key in list(buckets):
            launch(buckets.pop(key))
        if pending is not None:
            finish(pending)
        while writes:
            drain(block=True)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return scored

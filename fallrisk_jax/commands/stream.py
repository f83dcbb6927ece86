"""``fallrisk score`` over many inputs, streamed (``batch.stream``) or on Dask workers (``batch.cluster``):
the flags, the shared outputs (``OUT/summary.csv``, ``OUT/errors.jsonl``), the progress bar (rooms/s) and
the closing line. Argument handling and printing only."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fallrisk_jax.commands.output import OK, SOME_FAILED
from fallrisk_jax.errors import InputError

STREAM_MIN = 64  # more inputs than this are streamed without being asked


def add_stream_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("many inputs (streamed: chunks, bounded memory, OUT/summary.csv)")
    g.add_argument("--stream", action="store_true",
                   help=f"stream the inputs (the default past {STREAM_MIN} inputs, or with any flag below)")
    g.add_argument("--batch-size", type=int, metavar="N",
                   help="inputs scored in one device program (default 32)")
    g.add_argument("--jobs", type=int, metavar="N",
                   help="host workers for parsing, perception and writing (default: cores - 1; 0: none)")
    g.add_argument("--pool", choices=("thread", "process"), default="thread",
                   help="the host workers: threads (default; faster on 2 cores) or spawned processes")
    g.add_argument("--resume", action="store_true", help="skip inputs whose OUT/<input>/risk.json exists")
    g.add_argument("--scheduler", metavar="ADDR",
                   help="score on Dask workers: tcp://HOST:8786, or local:N for N workers on this machine")


def add_cache_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-cache", action="store_true",
                   help="skip JAX's persistent compilation cache (default: on, in the user's cache folder)")


def wants_stream(args, n_inputs: int) -> bool:
    return bool(getattr(args, "stream", False) or getattr(args, "resume", False)
                or getattr(args, "scheduler", None) or getattr(args, "batch_size", None) is not None
                or getattr(args, "jobs", None) is not None or n_inputs > STREAM_MIN)


def check_args(args) -> None:
    """Bad stream flags, before any work."""
    if args.batch_size is not None and args.batch_size < 1:
        raise InputError(f"--batch-size {args.batch_size}: give a whole number >= 1 (inputs per program)")
    if args.jobs is not None and args.jobs < 0:
        raise InputError(f"--jobs {args.jobs}: give a whole number >= 0 (host worker processes)")
    if args.figures and args.scheduler:
        raise InputError("--figures with --scheduler: figures are written by plain runs only; drop one")


def _backfill(summary, paths, opts) -> None:
    """--resume: an input whose risk.json exists but whose rows are missing (interrupted in between) gets
    its rows from the risk.json."""
    from fallrisk_jax.batch.outputs import summary_rows
    from fallrisk_jax.batch.stream import target

    have = summary.inputs()
    for p in paths:
        t = target(opts.out, p)
        if str(p) not in have and t.is_file():
            doc = json.loads(t.read_text())
            summary.add(summary_rows(str(p), doc, doc["config"]["fields"]))


def score_stream(args, vs, paths: list[Path], failed: list[dict]) -> int:
    """Stream ``paths`` (``failed``: what discovery already logged, --keep-going)."""
    from tqdm import tqdm

    from fallrisk_jax.batch.outputs import ErrorLog, Summary
    from fallrisk_jax.batch.stream import Options, default_jobs, run_stream, todo
    from fallrisk_jax.config import parse_set

    check_args(args)
    opts = Options(out=args.out, field=args.field, config=args.config,
                   sets=tuple(parse_set(args.set).items()), params=args.params,
                   batch_size=args.batch_size or 32, jobs=default_jobs() if args.jobs is None else args.jobs,
                   pool=args.pool, resume=args.resume, keep_going=args.keep_going, figures=args.figures,
                   no_cache=args.no_cache)
    connection = None
    if args.scheduler:  # a bad or unreachable scheduler is refused before anything is written
        from fallrisk_jax.batch.cluster import connect

        connection = connect(args.scheduler)
    out = Path(args.out)
    labels = [lab for v in vs for lab in v.labels]
    try:
        summary = Summary(out, labels, args.resume)
    except BaseException:
        if connection is not None:
            from fallrisk_jax.batch.cluster import close

            close(connection)
        raise
    errors = ErrorLog(out)
    for f in failed:
        errors.add(f["input"], f["error"])
    rest = todo(paths, opts)
    if args.resume:
        _backfill(summary, paths, opts)
    bar = tqdm(total=len(paths) + len(failed), initial=len(paths) - len(rest) + len(failed), unit="room",
               file=sys.stderr, disable=args.quiet or not sys.stderr.isatty(), smoothing=0.1)
    t0 = time.perf_counter()
    try:
        if args.scheduler:
            from fallrisk_jax.batch.cluster import run_cluster

            n = run_cluster(rest, opts, connection, lambda i, r: summary.add(r), errors.add, bar.update)
        else:
            n = run_stream(rest, opts, lambda i, r: summary.add(r), errors.add, bar.update)
    finally:
        bar.close()
        errors.close()
        summary.finish()
    dt = time.perf_counter() - t0
    if not args.quiet:
        print(f"scored {n} inputs in {dt:.1f} s ({n / max(dt, 1e-9):.1f} rooms/s); "
              f"{len(paths) - len(rest)} already scored; {errors.count} failed; "
              f"rows in {summary.path}", file=sys.stderr)
    if errors.count:
        print(f"{errors.count} of {len(paths) + len(failed)} inputs failed; listed in {errors.path}",
              file=sys.stderr)
        return SOME_FAILED
    return OK

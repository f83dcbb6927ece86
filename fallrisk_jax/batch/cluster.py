"""Many scans on several machines: the streaming runner on Dask distributed workers.

``fallrisk score scans/ --out OUT --scheduler tcp://HOST:8786`` sends shares of the inputs (a few chunks
each) to the workers of a running Dask scheduler; ``--scheduler local:N`` starts a ``LocalCluster`` of N
worker processes on this machine. Every worker runs the same runner as a plain run (``stream.run_stream``:
perception, padding, scoring, writing ``OUT/<input>/risk.json``) on its share and returns the summary rows
and failures; the client shows the progress and writes ``OUT/summary.csv`` and ``OUT/errors.jsonl``. Inputs,
``--out``, ``--config`` and ``--params`` must be paths every worker can read and write (a shared file
system); the client sends them as absolute paths.

Why Dask and not Ray: the work is a plain map of independent, file-in / file-out tasks with no shared state
between them, which ``Client.map`` covers; Dask distributed is pure Python on PyPI (no daemon or binary wheel
of its own to match across machines), its scheduler and workers start from one command each, and a
``LocalCluster`` of processes runs the same code in CI.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from fallrisk_jax.errors import InputError

SHARE_CHUNKS = 4  # a worker's share: this many chunks of --batch-size inputs


def connect(scheduler: str):
    """``(Client, LocalCluster or None)`` for ``--scheduler``; a bad address is an ``InputError``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--scheduler needs Dask distributed, which is not installed; "
                         "pip install 'fallrisk_jax[cluster]' (or dask[distributed])") from None
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
            assert n >= 1
        except (ValueError, AssertionError):
            raise InputError(f"--scheduler {scheduler}: give local:N with N >= 1 workers, "
                             f"or a scheduler address tcp://HOST:8786") from None
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    if "://" not in scheduler:
        raise InputError(f"--scheduler {scheduler}: give a scheduler address such as tcp://HOST:8786, "
                         f"or local:N")
    try:
        return Client(scheduler, timeout="20s"), None
    except OSError as e:
        raise InputError(f"--scheduler {scheduler}: cannot reach the scheduler ({e}); start one with "
                         f"`dask scheduler` and workers with `dask worker {scheduler}`") from None


def run_share(paths: list[str], opts) -> tuple[list, list]:
    """On a worker: the runner over one share; ``([(input, rows)], [(input, error)])``."""
    from fallrisk_jax.batch import cache
    from fallrisk_jax.batch.stream import run_stream

    if not getattr(opts, "no_cache", False):
        cache.enable()
    done: list = []
    failed: list = []
    run_stream([Path(p) for p in paths], opts, lambda i, r: done.append((i, r)),
               lambda i, e: failed.append((i, e)))
    return done, failed


def _absolute(p: str | None) -> str | None:
    return None if p is None else str(Path(p).resolve())


def run_cluster(paths: list[Path], opts, connection, on_done: Callable[[str, list], None],
                on_fail: Callable[[str, str], None], on_tick: Callable[[int], None] | None = None) -> int:
    """Score ``paths`` on the workers of ``connection`` (from ``connect``, closed here); returns how many
    were scored. Without ``keep_going`` the first failure cancels what is left and raises ``InputError``."""
    tick = on_tick or (lambda n: None)
    names = {str(Path(p).resolve()): str(p) for p in paths}
    wopts = dataclasses.replace(opts, out=_absolute(opts.out), config=_absolute(opts.config),
                                params=_absolute(opts.params), jobs=0, keep_going=True, progress=False)
    size = max(1, opts.batch_size * SHARE_CHUNKS)
    absolute = list(names)
    shares = [absolute[i:i + size] for i in range(0, len(absolute), size)]
    client, cluster = connection
    scored = 0
    try:
        from distributed import as_completed

        futures = client.map(run_share, shares, opts=wopts, pure=False)
        for fut in as_completed(futures):
            done, failed = fut.result()
            for path, rows in done:
                on_done(names[path], [[names[path]] + r[1:] for r in rows])
            scored += len(done)
            for path, err in failed:
                if not opts.keep_going:
                    client.cancel(futures)
                    raise InputError(err.replace(path, names[path]))
                on_fail(names[path], err.replace(path, names[path]))
            tick(len(done) + len(failed))
    finally:
        close(connection)
    return scored


def close(connection) -> None:
    client, cluster = connection
    client.close()
    if cluster is not None:
        cluster.close()

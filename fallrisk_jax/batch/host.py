"""Host work for one input, as a pool worker runs it: read (parse, or perceive a scan), size, bucket and pad
(``scene.device.host_scene``). Returns small picklable results; no device work happens here, so workers do
not need an accelerator (they are started with ``JAX_PLATFORMS=cpu``)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from fallrisk_jax.errors import InputError


@dataclass(frozen=True)
class Settings:
    """What a worker needs to read and prepare inputs (picklable; paths as the user gave them)."""

    config: str | None = None
    sets: tuple[tuple[str, str], ...] = ()
    keep_cloud: bool = False  # --figures: the scan's cloud and segmentation travel back for the figures
    grid: bool = True  # the fields read the voxel grids (``engine.pipeline.reads_grid``): plan their painting


class SegSummary(NamedTuple):
    """What ``risk.json`` needs of a scan's segmentation (``report.risk_json.build_report``)."""

    n_points: list
    seen_fraction: list


class Prepared(NamedTuple):
    path: str
    spec: object  # SceneSpec
    host: object  # scene.device.HostScene, padded to its bucket
    key: tuple  # buckets.score_key of its bucket: inputs with one key are stacked into one batch
    cloud: object | None  # the scan's PointCloud (only with Settings.keep_cloud)
    seg: object | None  # Segmentation (keep_cloud) or SegSummary (scan) or None (scene JSON)
    warnings: tuple[str, ...]


class Failed(NamedTuple):
    path: str
    error: str  # one line


_CFG: dict = {}


def config_of(settings: Settings):
    """The settings' ``Config``, built once per process."""
    if settings not in _CFG:
        from fallrisk_jax.config import load_config

        _CFG[settings] = load_config(settings.config, dict(settings.sets))
    return _CFG[settings]


def one_line(e: BaseException) -> str:
    msg = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
    return " ".join(msg.split())


def prepare(path: str, settings: Settings) -> Prepared | Failed:
    """Read, size, bucket and pad one input; any failure is that input's ``Failed``."""
    from fallrisk_jax.batch.buckets import bucket, score_key
    from fallrisk_jax.inputs import read_input
    from fallrisk_jax.scene.device import host_scene, needed_shapes

    try:
        cfg = config_of(settings)
        spec, cloud, seg, warns = read_input(Path(path), cfg)
        shapes = bucket(needed_shapes(spec, cfg), cfg.grid.round_cells)
        host = host_scene(spec, cfg, shapes, raster=settings.grid)
        if seg is not None and not settings.keep_cloud:
            seg, cloud = SegSummary(list(seg.n_points), list(seg.seen_fraction)), None
        return Prepared(path, spec, host, score_key(shapes, settings.grid), cloud, seg, tuple(warns))
    except Exception as e:  # noqa: BLE001 - any failure of one input is that input's failure
        return Failed(path, one_line(e))


def prepare_many(paths: list[str], settings: Settings) -> list[Prepared | Failed]:
    return [prepare(p, settings) for p in paths]


def init_worker() -> None:
    """A pool worker: host work only, on the CPU (never claim the accelerator the main process scores on)."""
    os.environ["JAX_PLATFORMS"] = "cpu"

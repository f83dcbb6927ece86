"""Static settings (``Config``): hashable frozen dataclasses, TOML files and ``--set a.b=v`` overrides.

Everything here is *static* under ``jax.jit`` (sizes, bin counts, switches, fixed physical constants of the
disturbance families).  Quantities a user may want gradients for or wants to fit live in ``params.Params``;
their starting values are read from this config by ``params.init_params`` (e.g. ``earthquake.pga_g``).
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from fallrisk_jax.errors import InputError, read_parsed
from fallrisk_jax.perception.config import PerceptionConfig


@dataclass(frozen=True)
class GridConfig:
    voxel_size_m: float = 0.05  # occupancy resolution
    margin_m: float = 0.5  # free space kept around the scene's bounds
    round_cells: int = 8  # grid dims rounded up to a multiple of this (fewer recompiles across scenes)
    max_height_m: float = 2.5  # the grid reaches at least this high (head room for walkers)
    max_cells: int = 50_000_000  # cells: larger voxel grids are refused before allocation (~200 MB each)


@dataclass(frozen=True)
class InputConfig:
    # points: larger clouds are refused before their data is read (perceiving takes ~200 B a point, measured:
    # 10M points peak at 2 GB, so the default stays within 8 GB)
    max_points: int = 40_000_000


# the one source of the material defaults (scene JSON, scans and the validator fall back to these)
DEFAULT_DENSITY_KG_M3 = 700.0  # the paper's wood-like default, for objects without density/mass
DEFAULT_FRICTION = 0.6  # the paper's default, for objects (and surfaces) without friction


@dataclass(frozen=True)
class MaterialConfig:
    density_kg_m3: float = DEFAULT_DENSITY_KG_M3
    friction: float = DEFAULT_FRICTION


@dataclass(frozen=True)
class PhysicsConfig:
    n_directions: int = 16  # horizontal push directions, evenly spaced from +x toward +y
    gravity: float = 9.81
    restitution: float = 0.5  # initial value of Params.restitution (1 = the paper's elastic collision)
    # a ball's c_rr (force / weight): firm ball on wood; steel ~0.001, rubber ~0.03
    rolling_resistance: float = 0.01
    # room walls (scene JSON "room": {"size": .., "walls": true}, or room_walls for every room size): a
    # support edge whose whole length lies within wall_gap_m of a wall, facing it, cannot be left that way
    room_walls: bool = False
    wall_gap_m: float = 0.05


@dataclass(frozen=True)
class RiskConfig:
    indicator: str = "ratio"  # "ratio": sigma(log(W/B)/tau); "difference": sigma((W-B)/tau_J) (paper eq. 2)
    tau: float = 0.25  # initial Params.tau: log-ratio softness (ratio) or joules (difference)
    length_softness_m: float = 0.01  # softness of "does a toppled object land off its support"
    flag_p_fall: float = 0.2  # an object is flagged in a field when p_fall >= this
    max_stack_depth: int = 8  # objects in the tallest stack (resting one on another) the risk stage carries


@dataclass(frozen=True)
class EarthquakeConfig:
    pga_g: float = 0.3  # initial Params.pga_g: peak horizontal ground acceleration, in g
    freq_lo_hz: float = 1.5  # dominant ground frequency, uniform over [lo, hi] across quakes
    freq_hi_hz: float = 5.0
    n_freq: int = 4  # frequency samples (quantile midpoints)
    strong_s: float = 1.85  # initial Params.strong_motion_s: effective duration of strong shaking (s); sets
    #                         the number of half-cycles: the envelope's energy-equivalent duration. The
    #                         simulated truth does not pin it (calib/README.md: the fit's loss is flat in it)
    pulse_freq_ratio: float = 0.5  # initial Params.pulse_freq_ratio: the damaging pulses' frequency / f_g.
    #                                Fitted (calib/README.md) at its lower bound, the median frequency of
    #                                the reference's velocity spectrum (acceleration spectrum: 0.83 f_g)
    pgd_per_pga_s2: float = 0.0427  # peak ground displacement / peak acceleration (s^2): how far a ball,
    #                               which stays put while its support moves under it, can roll (sim.py's
    #                               records: median)
    component_peak_share: float = 0.87  # peak of the shaking along one direction / pga (pga: the peak of the
    #                                     horizontal magnitude |(a_x, a_y)|; scripts/derive_quake_defaults.py)
    roll_after_share: float = 0.866  # initial Params.roll_after_share: share of the 3 s record still to come
    #                                  when a cylinder topples (from then on it rolls freely on its side).
    #                                  Fitted (calib/README.md) at its upper bound, a topple at 0.4 s, where
    #                                  the flat envelope starts (the strongest pulse comes at 1.25 s: 0.58)


@dataclass(frozen=True)
class WindConfig:
    speed_ms: float = 12.0  # initial Params.wind_speed
    direction_deg: float | None = None  # towards which it blows; None = all directions equally likely
    jitter_deg: float = 15.0  # direction spread when a direction is given
    gust_frac: float = 0.25  # gust standard deviation as a share of the mean speed
    gust_time_s: float = 0.4  # gust correlation time
    duration_s: float = 3.0
    n_speed: int = 16  # gust samples (quantile midpoints of each object's gust response, engine.wind)
    air_density: float = 1.2
    ray_length_m: float = 1.0  # shelter: a ray that meets something this close upwind removes 1/5 of the drag
    ray_offset: float = 0.6  # the side rays at +-this share of the half-width, the others of the half-height


@dataclass(frozen=True)
class HumanConfig:
    hand_mass_kg: float = 1.8  # initial effective hand mass (hand + forearm segment, see notes)
    foot_mass_kg: float = 4.5  # initial effective foot mass (foot + shank)
    motion_scale: float = 1.0  # initial Params.motion_scale (multiplies limb speeds)
    path_temperature: float = 0.1  # initial Params.path_temperature (soft shortest paths, in step costs)
    n_sources: int = 32  # sampled path sources (each to all targets; the path solves scale with it)
    seed: int = 0
    # walkable floor and path grid (fallrisk_jax/human.py)
    cell_m: float = 0.1  # path-grid cell (occupancy columns max-pooled to it)
    person_height_m: float = 1.8  # a column is walkable when free from floor_clearance up to this
    body_radius_m: float = 0.2  # walkable cells keep this distance from obstacles and the room's walls
    floor_clearance_m: float = 0.05  # voxels lower than this (floor noise, rugs) do not block walking
    # secondary motion: reach and size of the limbs beyond the mocap body model
    hand_reach_m: float = 0.2  # a swinging hand reaches this far beyond its lateral offset
    foot_reach_m: float = 0.1
    hand_radius_m: float = 0.04
    foot_radius_m: float = 0.045
    hand_band_pad_m: float = 0.1  # vertical half-extent of the hand around its height band
    foot_band_pad_m: float = 0.04
    path_tol: float = 1e-3  # primary_field convergence: soft distances (cell-cost units)
    path_lin_rtol: float = 1e-4  # and the flow solves (relative)


@dataclass(frozen=True)
class Config:
    grid: GridConfig = field(default_factory=GridConfig)
    input: InputConfig = field(default_factory=InputConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    risk: RiskConfig = field(default_factory=RiskConfig)
    earthquake: EarthquakeConfig = field(default_factory=EarthquakeConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    human: HumanConfig = field(default_factory=HumanConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)  # scans -> SceneSpec (own module)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _show(v) -> str:
    if isinstance(v, tuple):
        return ",".join(map(str, v))
    return str(v).lower() if isinstance(v, bool) else str(v)


def _coerce(value: Any, current: Any, key: str, typ: Any) -> Any:
    allows_none = "None" in str(typ)
    if value is None or (isinstance(value, str) and value.lower() in ("none", "null", "")):
        if allows_none:
            return None
        raise InputError(f"config key {key} cannot be empty; give a value")
    base = current
    if base is None:
        base = 0.0  # optional floats
    try:
        if isinstance(base, bool):
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                return value.lower() in ("true", "1")
            return bool(value)
        if isinstance(base, int):
            return int(value)
        if isinstance(base, float):
            v = float(value)
            if not math.isfinite(v):
                raise ValueError
            return v
        if isinstance(base, str):
            return str(value)
        if isinstance(base, tuple):
            return tuple(value) if not isinstance(value, str) else tuple(v for v in value.split(",") if v)
    except (TypeError, ValueError):
        kind = {bool: "true or false", int: "a whole number", float: "a finite number",
                tuple: "a list"}.get(type(base), type(base).__name__)
        raise InputError(f"config key {key}: cannot use {value!r}; give {kind}, "
                         f"e.g. {key}={_show(base)}") from None
    return value


def apply_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """Return ``cfg`` with dotted keys (``"wind.speed_ms"``) replaced. Unknown keys raise ``InputError``."""
    sections = {f.name: f for f in fields(cfg)}
    updates: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        parts = key.split(".")
        if len(parts) != 2 or parts[0] not in sections:
            raise InputError(f"unknown config key {key!r}; use section.key with section one of "
                             f"{sorted(sections)}")
        sec, name = parts
        sub = getattr(cfg, sec)
        sub_fields = {f.name: f for f in fields(sub)}
        if name not in sub_fields:
            raise InputError(f"unknown config key {key!r}; {sec} has {sorted(sub_fields)}")
        updates.setdefault(sec, {})[name] = _coerce(value, getattr(sub, name), key, sub_fields[name].type)
    new = {sec: replace(getattr(cfg, sec), **vals) for sec, vals in updates.items()}
    out = replace(cfg, **new)
    validate(out)
    return out


def validate(cfg: Config) -> None:
    def pos(v, k):
        if not v > 0:
            raise InputError(f"config key {k} must be > 0, got {v}")
    pos(cfg.grid.voxel_size_m, "grid.voxel_size_m")
    pos(cfg.grid.max_cells, "grid.max_cells")
    pos(cfg.input.max_points, "input.max_points")
    pos(cfg.earthquake.pga_g, "earthquake.pga_g")
    pos(cfg.wind.speed_ms, "wind.speed_ms")
    pos(cfg.risk.tau, "risk.tau")
    pos(cfg.physics.rolling_resistance, "physics.rolling_resistance")
    pos(cfg.physics.wall_gap_m, "physics.wall_gap_m")
    pos(cfg.risk.max_stack_depth, "risk.max_stack_depth")
    pos(cfg.earthquake.pgd_per_pga_s2, "earthquake.pgd_per_pga_s2")
    pos(cfg.physics.restitution + 1e-9, "physics.restitution")
    if not 0 <= cfg.physics.restitution <= 1:
        raise InputError(f"physics.restitution must be in [0, 1], got {cfg.physics.restitution}")
    if cfg.physics.n_directions < 8:
        raise InputError("physics.n_directions must be >= 8 (the issue asks for at least 8 directions)")
    if cfg.risk.indicator not in ("ratio", "difference"):
        raise InputError(f"risk.indicator must be 'ratio' or 'difference', got {cfg.risk.indicator!r}")
    if cfg.earthquake.freq_hi_hz < cfg.earthquake.freq_lo_hz:
        raise InputError("earthquake.freq_hi_hz must be >= earthquake.freq_lo_hz")


def parse_set(items: list[str] | None) -> dict[str, str]:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise InputError(f"--set {it!r}: expected key=value, e.g. --set wind.speed_ms=12")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    cfg = Config()
    if path is not None:
        data = read_parsed(path, tomllib.loads, "TOML", prefix="config ")
        cfg = apply_overrides(cfg, flatten(data))
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    validate(cfg)
    return cfg

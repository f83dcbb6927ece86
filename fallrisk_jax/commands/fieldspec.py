"""``--field``: one syntax for every command.

A comma list of ``field[:key=value[:key=value]]`` (``earthquake:pga_g=0.5,wind:speed_ms=12``); ``key=value``
sets that field's config section (``earthquake.pga_g``), ``all`` is earthquake, wind and human.  The
validator's old names stay as aliases: ``earthquake_0.5g`` = ``earthquake:pga_g=0.5``, ``wind_12`` =
``wind:speed_ms=12``.

A ``Variant`` is what one compiled ``score`` call needs: a config, ``Params`` and the fields with their report
labels.  Keys that only set the starting value of a ``Params`` leaf (``pga_g``, ``speed_ms``, ...) go to the
``Params``, not the config, so variants of one field that differ only there share one compile.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fallrisk_jax.errors import InputError

ALL = ("earthquake", "wind", "human")
# config key -> Params physical name (init_params reads these keys)
PARAM_KEYS = {
    "earthquake.pga_g": "pga_g",
    "earthquake.strong_s": "strong_motion_s",
    "earthquake.pulse_freq_ratio": "pulse_freq_ratio",
    "earthquake.roll_after_share": "roll_after_share",
    "wind.speed_ms": "wind_speed_ms",
    "human.motion_scale": "motion_scale",
    "human.hand_mass_kg": "hand_mass_kg",
    "human.foot_mass_kg": "foot_mass_kg",
    "human.path_temperature": "path_temperature",
}
# what "stronger" means per field: (config key in its section, Params name, the ladder tried upward)
STRONGER = {
    "earthquake": ("pga_g", "pga_g", (0.4, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0)),
    "wind": ("speed_ms", "wind_speed_ms", (15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0)),
    "human": ("motion_scale", "motion_scale", (1.5, 2.0, 3.0, 5.0, 10.0)),
}
# registered fields that do not apply to a room (their own command scores them)
NOT_ROOM_FIELDS = {"push": "the Physion towers' field (fallrisk physion), not a room's"}
_ALIASES = (
    (re.compile(r"earthquake_([0-9.]+)g"), "earthquake", "pga_g"),
    (re.compile(r"wind_([0-9.]+)"), "wind", "speed_ms"),
)


@dataclass(frozen=True)
class FieldSpec:
    name: str
    sets: tuple[tuple[str, str], ...] = ()  # (key in the field's config section, value as typed)

    @property
    def label(self) -> str:
        return self.name + "".join(f":{k}={v}" for k, v in self.sets)

    def overrides(self) -> dict[str, str]:
        return {f"{self.name}.{k}": v for k, v in self.sets}


def _one(item: str, option: str) -> FieldSpec:
    for rx, name, key in _ALIASES:
        m = rx.fullmatch(item)
        if m:
            return FieldSpec(name, ((key, m.group(1)),))
    if item.split(":")[0].strip() == "all":
        raise InputError(
            f"{option}: {item!r}: all takes no settings; name the field, e.g. earthquake:pga_g=0.5"
        )
    if re.fullmatch(r"human_x\d+_derived", item):
        raise InputError(f"{option}: {item} is derived from human (1-(1-p)^N), not a field; use human")
    name, *rest = item.split(":")
    name = name.strip()
    from fallrisk_jax.engine.fields import FIELDS, PLUGINS, get_field

    if name in NOT_ROOM_FIELDS:
        raise InputError(f"{option}: {name} is {NOT_ROOM_FIELDS[name]}; use earthquake, wind or human")
    try:
        get_field(name)
    except KeyError:
        known = ", ".join(sorted((set(FIELDS) | set(PLUGINS)) - set(NOT_ROOM_FIELDS)))
        raise InputError(
            f"{option}: unknown field {name!r}; known: {known}; write field[:key=value], "
            f"e.g. earthquake:pga_g=0.5, or all"
        ) from None
    except ImportError as e:
        raise InputError(f"{option}: field {name!r} failed to import ({e}); reinstall the package") from None
    sets = []
    for kv in rest:
        k, eq, v = kv.partition("=")
        if not eq or not k.strip() or not v.strip():
            raise InputError(f"{option}: {item!r}: expected field:key=value, e.g. earthquake:pga_g=0.5")
        sets.append((k.strip(), v.strip()))
    return FieldSpec(name, tuple(sets))


def parse_fields(text: str, option: str = "--field", allow_all: bool = True) -> list[FieldSpec]:
    """``"earthquake:pga_g=0.5,wind"`` -> FieldSpecs (``InputError`` naming the bad item)."""
    out: list[FieldSpec] = []
    for item in (s.strip() for s in str(text).split(",")):
        if not item:
            continue
        if item == "all" and allow_all:
            out.extend(FieldSpec(n) for n in ALL)
        else:
            out.append(_one(item, option))
    if not out:
        raise InputError(f"{option}: name at least one field, e.g. {option} earthquake")
    if len({s.label for s in out}) != len(out):
        raise InputError(f"{option}: a field is named twice with the same settings; name it once")
    return out


@dataclass
class Variant:
    cfg: object  # Config: compiled with it (Params keys left at their defaults)
    params: object  # Params
    fields: tuple[str, ...]
    labels: tuple[str, ...]  # report column per field


def _check_keys(spec: FieldSpec, option: str) -> None:
    from fallrisk_jax.config import Config

    sec = Config().to_dict().get(spec.name)
    for k, _ in spec.sets:
        if sec is None:
            raise InputError(f"{option}: field {spec.name!r} has no settings; write it without :key=value")
        if k not in sec:
            raise InputError(f"{option}: {spec.name} has no setting {k!r}; it has {', '.join(sorted(sec))}")


def variants(
    specs: list[FieldSpec],
    config: str | None,
    sets: dict,
    params_path: str | None = None,
    option: str = "--field",
) -> list[Variant]:
    """One variant for all specs when each field is named once (plain labels), else one per spec (labelled
    ``earthquake:pga_g=0.5``)."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import from_physical, init_params

    for s in specs:
        _check_keys(s, option)
    names = [s.name for s in specs]
    repeated = len(set(names)) != len(names)
    groups = [[s] for s in specs] if repeated else [specs]
    out = []
    for group in groups:
        over = {k: v for s in group for k, v in s.overrides().items()}
        load_config(config, {**sets, **over})  # validates every value (bounds, types) with the config's rules
        cfg = load_config(config, {**sets, **{k: v for k, v in over.items() if k not in PARAM_KEYS}})
        if params_path:
            from fallrisk_jax.fitting.calibrate import load_params_json

            base = load_params_json(params_path, cfg)
        else:
            base = init_params(cfg)
        params = from_physical({PARAM_KEYS[k]: v for k, v in over.items() if k in PARAM_KEYS}, base=base)
        labels = tuple(s.label if repeated and names.count(s.name) > 1 else s.name for s in group)
        out.append(Variant(cfg, params, tuple(s.name for s in group), labels))
    return out


def one_each(specs: list[FieldSpec], option: str = "--field") -> None:
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{option}: {dup[0]} is named twice; this command takes one setting per field")


def params_read(scene, params, cfg, fields: tuple[str, ...]) -> set[str]:
    """Physical names of the ``Params`` leaves that ``score(scene, ., cfg, fields)`` depends on (dead-code
    elimination of its jaxpr: structural, not a gradient that may happen to be 0)."""
    import jax

    from fallrisk_jax.engine.params import PHYSICAL
    from fallrisk_jax.engine.pipeline import score

    leaf_to_name = {leaf: n for n, (leaf, _, _) in PHYSICAL.items()}
    closed = jax.make_jaxpr(lambda p: jax.tree_util.tree_leaves(score(scene, p, cfg, fields)))(params)
    try:
        from jax._src.interpreters import partial_eval as pe

        _, used = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars))
    except (ImportError, AttributeError):  # pragma: no cover - jax moved it: assume every leaf is read
        used = [True] * len(params)
    return {leaf_to_name[f] for f, u in zip(type(params)._fields, used, strict=True) if u}


def stronger(name: str, params, p_fall_of: Callable, thr: float):
    """The weakest setting above the current one on ``STRONGER[name]``'s ladder at which some object gets
    ``p_fall >= thr``: ``(value, object index, p_fall)``, ``None`` when none does, or ``()`` for a field
    without a strength.  ``p_fall_of(params) -> [K]`` p_fall of the real objects."""
    from fallrisk_jax.engine.params import from_physical, to_physical

    if name not in STRONGER:
        return ()
    _, pname, ladder = STRONGER[name]
    now = to_physical(params)[pname]
    for v in ladder:
        if v <= now * 1.0001:
            continue
        p = np.asarray(p_fall_of(from_physical({pname: v}, base=params)), float)
        if p.size and p.max() >= thr:
            k = int(np.argmax(p))
            return v, k, float(p[k])
    return None


def nothing_at_risk(labels, names: list[str], p_now: dict[str, np.ndarray], found: dict, thr: float) -> str:
    """One line: nothing is flagged, and which stronger ``--field`` setting would flag something."""
    tips = []
    for label, hit in found.items():
        base = label.split(":")[0]
        if hit == ():
            continue
        key = STRONGER[base][0]
        if hit is None:
            tips.append(f"{base} flags nothing even at {key}={STRONGER[base][2][-1]:g}")
        else:
            v, k, p = hit
            tips.append(f"--field {base}:{key}={v:g} would flag {names[k]} (p_fall {p:.2f})")
    top = np.max(np.stack([np.asarray(p, float) for p in p_now.values()]), axis=0)
    k = int(np.argmax(top))
    where = f", {names[k]}" if top[k] >= 0.005 else ""
    line = f"nothing at risk under {', '.join(labels)}: every p_fall < {thr:g} (highest {top[k]:.2f}{where})"
    return line + ("; " + "; ".join(tips) if tips else "")

"""Hypothesis strategies for the engine's property tests: random rooms (scene JSON dicts) and extreme Params.

Every room fits ``helpers.SHAPES`` (K=4 objects, one table, one shelf, the floor) inside a square room centred
on the origin, so one compile serves every example and the voxel lattice is the same after a translation by
whole voxels or a 90 degree turn about the origin (``transform``): only values vary between examples.
"""
from __future__ import annotations

import copy
import math

import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from fallrisk_jax.engine.params import BOUNDS, PHYSICAL, Params

ROOM = 4.5  # m: square room centred on the origin (grid 5.5 m = 110 voxels <= SHAPES.grid)
VOXEL = 0.05  # the default config's voxel size
MAX_SHIFT = 7  # voxels: translations stay inside the room
GAP = 2 * VOXEL  # objects keep this far apart (bounding boxes), so no voxel is claimed by two of them

# bounded, deterministic runs (CI): no deadline, derandomized, no example database
FAST = settings(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                       HealthCheck.data_too_large])


def props(n: int) -> settings:
    """``@settings`` for a property with ``n`` examples."""
    return settings(FAST, max_examples=n)


def _log_uniform(lo: float, hi: float):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


LENGTH = st.one_of(st.sampled_from([0.005, 0.6]), _log_uniform(0.005, 0.6))  # tiny ... huge
FRICTION = st.one_of(st.sampled_from([0.0, 1e-3, 1.5]), st.floats(0.0, 1.5))


@st.composite
def table(draw):
    return {"name": "table", "type": "table",
            "pos": [draw(st.floats(-0.9, -0.3)), draw(st.floats(-0.3, 0.3))],
            "yaw_deg": draw(st.floats(-180, 180)),
            "size": [draw(st.floats(0.3, 1.2)), draw(st.floats(0.3, 0.8))],
            "height": draw(st.floats(0.3, 0.8))}


@st.composite
def shelf(draw):
    H = draw(st.floats(0.9, 1.4))
    return {"name": "shelf", "type": "shelf", "pos": [draw(st.floats(1.0, 1.3)), draw(st.floats(-0.3, 0.3))],
            "yaw_deg": draw(st.floats(-180, 180)),
            "size": [draw(st.floats(0.5, 0.9)), draw(st.floats(0.25, 0.4)), H],
            "boards": [0.05, round(H / 2, 3), H], "back": draw(st.booleans())}


@st.composite
def an_object(draw, name: str, furniture: list[dict], edges: bool = True):
    shape = draw(st.sampled_from(["box", "cylinder", "sphere"]))
    o = {"name": name, "shape": shape, "friction": draw(FRICTION)}
    if shape == "box":
        o["size"] = [draw(LENGTH), draw(LENGTH), draw(LENGTH)]
        o["yaw_deg"] = draw(st.floats(-180, 180))
    elif shape == "cylinder":
        o["radius"], o["height"] = 0.5 * draw(LENGTH), draw(LENGTH)
    else:
        o["radius"] = 0.5 * draw(LENGTH)
    if draw(st.booleans()):
        o["mass"] = draw(_log_uniform(1e-3, 50.0))
    else:
        o["density"] = draw(_log_uniform(20.0, 8000.0))
    where = draw(st.sampled_from(["table", "shelf/0", "shelf/1", "shelf/2", "floor"]))
    if where == "floor":
        o["support"], o["at"] = "floor", [draw(st.floats(-1.5, 1.5)), draw(st.floats(1.35, 1.55))]
        return o
    f = furniture[0] if where == "table" else furniture[1]
    sx, sy = (f["size"][0], f["size"][1]) if where == "table" else (f["size"][0] - 0.04, f["size"][1] - 0.02)
    # anywhere on the top, its edges and corners included (the COM may sit exactly on an edge); without
    # ``edges``, strictly inside (a COM exactly on an edge has exit distance 0 or +-1e-8 by float rounding,
    # and with no load in that direction the ratio indicator gives 1/2 at W = B = 0 but 0 at W = 0 < B)
    where_on = st.floats(-0.5, 0.5) if edges else st.floats(-0.49, 0.49)
    fx = draw(st.one_of(st.sampled_from([-0.5, 0.5, 0.0] if edges else [0.0]), where_on))
    fy = draw(st.one_of(st.sampled_from([-0.5, 0.5, 0.0] if edges else [0.0]), where_on))
    o["support"], o["at"] = where, [fx * sx, fy * sy]
    return o


@st.composite
def rooms(draw, min_objects: int = 1, max_objects: int = 4, edges: bool = True):
    """A random room (scene JSON dict): a table, a shelf and 1..4 objects on them or on the floor."""
    furniture = [draw(table()), draw(shelf())]
    n = draw(st.integers(min_objects, max_objects))
    objects = [draw(an_object(f"o{i}", furniture, edges)) for i in range(n)]
    return {"name": "prop", "room": {"size": [ROOM, ROOM]}, "furniture": furniture, "objects": objects}


def separated(spec, gap: float = GAP) -> bool:
    """No two objects' bounding boxes (turned footprints' circles x height) come within ``gap``."""
    boxes = []
    for o in spec.objects:
        r = 0.5 * math.hypot(o.size[0], o.size[1])
        c = np.asarray(o.center)
        ext = np.array([r, r, 0.5 * o.size[2]])
        boxes.append((c - ext, c + ext))
    for i in range(len(boxes)):
        for j in range(i):
            lo_i, hi_i = boxes[i]
            lo_j, hi_j = boxes[j]
            if np.all((lo_i < hi_j + gap) & (lo_j < hi_i + gap)):
                return False
    return True


def inside_room(spec, margin: float = MAX_SHIFT * VOXEL) -> bool:
    lo, hi = spec.bounds()
    return bool(np.all(np.abs(lo[:2]) < ROOM / 2 - margin) and np.all(np.abs(hi[:2]) < ROOM / 2 - margin)
                and hi[2] < 2.25)


def transform(d: dict, shift_voxels: tuple[int, int], quarter_turns: int) -> dict:
    """The room turned by ``quarter_turns`` x 90 deg about z (origin), then moved by whole voxels."""
    d = copy.deepcopy(d)
    t = quarter_turns % 4
    dx, dy = shift_voxels[0] * VOXEL, shift_voxels[1] * VOXEL

    def turn(x, y):
        for _ in range(t):
            x, y = -y, x
        return [x + dx, y + dy]

    for f in d["furniture"]:
        f["pos"] = turn(*f["pos"])
        f["yaw_deg"] = f.get("yaw_deg", 0.0) + 90.0 * t
    for o in d["objects"]:
        if o["support"] == "floor":  # on furniture "at" and "yaw_deg" are in the support's frame
            o["at"] = turn(*o["at"])
            o["yaw_deg"] = o.get("yaw_deg", 0.0) + 90.0 * t
    return d


@st.composite
def params(draw, base: Params):
    """Params with every leaf at its lower bound, upper bound, the config's value, or anywhere between."""
    leaves = dict(base._asdict())
    for name, (leaf, fwd, _) in PHYSICAL.items():
        lo, hi = BOUNDS[name]
        lo, hi = max(lo, 1e-6), min(hi, 1 - 1e-6) if name == "restitution" else hi
        kind = draw(st.sampled_from(["lo", "hi", "base", "any"]))
        if kind == "lo":
            leaves[leaf] = fwd(lo)
        elif kind == "hi":
            leaves[leaf] = fwd(hi)
        elif kind == "any":
            leaves[leaf] = draw(st.floats(fwd(lo), fwd(hi)))
        else:
            leaves[leaf] = float(leaves[leaf])
    dtype = base.log_tau.dtype
    return Params(**{k: jnp.asarray(v, dtype) for k, v in leaves.items()})

"""Host-side scene description (``SceneSpec``) and the primitive scene JSON reader.

A ``SceneSpec`` is what every input becomes before it goes to the device: primitive scene JSON
(``../shared/spec/scene-json.md``) is parsed here, and the perception stage builds the same structure from a
scan. Everything is plain numpy/float, in metres, z up, floor at z = 0 ("engine frame");
``SceneSpec.to_input`` maps engine-frame points back to the input's frame for reporting.

Conventions
-----------
* Polygons are convex, counter-clockwise, ``[P, 2]`` world xy. Edge ``i`` runs from vertex ``i`` to ``i+1``.
* ``Surface.blocked[i]`` is True where a wall (a shelf's side panel or back, a chair's back rest) stops an
  object from leaving the surface across edge ``i``.
* An object's ``center`` is the centre of its box/cylinder/sphere; ``com`` its centre of mass (equal for solid
  primitives; a scan's completed volume may differ).
* Shapes: ``"box"`` (stands with z up, turned by yaw), ``"cylinder"`` (upright), ``"sphere"`` (a ball,
  touching its support at one point; scene JSON ``{"shape": "sphere", "radius": r}``, an extension of the
  shared format).
* ``"room": {"size": [sx, sy], "walls": true}`` (an extension; the shared format's rooms have no walls) sets
  ``SceneSpec.room_walls``: walls at the room's bounds block the support edges along them (``scene.walls``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fallrisk_jax.config import DEFAULT_DENSITY_KG_M3, DEFAULT_FRICTION
from fallrisk_jax.errors import InputError, read_parsed
from fallrisk_jax.geom2d import circle_polygon, inside_convex, polygon_area, rect_polygon

__all__ = ["FLOOR", "SIDES", "Furniture", "ObjectSpec", "SceneSpec", "Solid", "Surface", "circle_polygon",
           "load_scene_json", "parse_scene", "polygon_area", "rect_polygon"]

FLOOR = "floor"
FLOOR_HALF_EXTENT = 50.0  # metres: the floor "polygon" when no room size is given (never left)
MAX_STACK = 100  # objects resting one on another (the reader recurses down a stack)


@dataclass(frozen=True)
class Surface:
    """A horizontal support surface: a table top, a shelf board, a seat, the floor, or an object's top
    face."""

    id: str
    owner: str  # furniture name, object name, or "floor"
    z: float  # height of the top face above the floor (m)
    polygon: np.ndarray  # [P, 2] convex CCW world xy
    blocked: np.ndarray  # [P] bool, edge i has a wall
    frame: tuple[float, float, float]  # (cx, cy, yaw rad): origin and axes of "at" offsets
    friction: float | None = None
    unbounded: bool = False  # the floor: objects on it never leave their support
    on_object: bool = False  # the top face of an object (a stack)


@dataclass(frozen=True)
class Solid:
    """An occupancy primitive (furniture part or object): a box, an upright cylinder or a sphere."""

    owner: str
    kind: str  # "box" | "cylinder" | "sphere"
    center: tuple[float, float, float]
    # full extents along its own x, y, z (cylinder: 2r, 2r, h; sphere: 2r x 3)
    size: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class Furniture:
    name: str
    type: str  # table | box | shelf | chair | scan
    solids: tuple[Solid, ...]
    surfaces: tuple[str, ...]
    footprint: np.ndarray  # [4, 2] CCW world xy; edges ordered -y, +x, +y, -x of the local frame
    open_sides: tuple[str, ...]  # local sides people can walk past ("+x", "-x", "+y", "-y")
    height: float
    kind: str | None = None
    seat_height: float | None = None  # chairs: where a person sits


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    shape: str  # "box" | "cylinder" | "sphere"
    size: tuple[float, float, float]  # full extents (cylinder: 2r, 2r, h; sphere: 2r, 2r, 2r)
    center: tuple[float, float, float]  # centre of the primitive, world
    com: tuple[float, float, float]  # centre of mass, world
    yaw: float  # rad
    support: str  # Surface.id
    volume: float  # m^3
    density: float  # kg/m^3
    mass: float | None  # kg, overrides density * volume
    friction: float
    cd: float  # drag coefficient
    kind: str | None = None

    @property
    def base_mass(self) -> float:
        """kg: ``mass`` when given, else ``density x volume`` (before ``Params.mass_scale``)."""
        return self.mass if self.mass is not None else self.density * self.volume


@dataclass
class SceneSpec:
    name: str
    surfaces: list[Surface]
    furniture: list[Furniture]
    objects: list[ObjectSpec]
    room_size: tuple[float, float] | None = None
    # walls stand at the room's bounds (scene JSON "room": {"walls": true}); None: as config
    # ``physics.room_walls`` says (the shared format's rooms have none)
    room_walls: bool | None = None
    floor_friction: float = DEFAULT_FRICTION
    # engine frame -> input frame (4x4); identity for primitive scenes
    to_input_frame: np.ndarray = field(default_factory=lambda: np.eye(4))
    info: dict = field(default_factory=dict)  # extra report fields (perception: up, floor, supports)
    source: str = ""

    def surface(self, sid: str) -> Surface:
        for s in self.surfaces:
            if s.id == sid:
                return s
        raise KeyError(sid)

    def to_input(self, pts: np.ndarray) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(pts, dtype=float))
        h = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ self.to_input_frame.T
        return h[:, :3]

    def solids(self) -> list[Solid]:
        out = [s for f in self.furniture for s in f.solids]
        for o in self.objects:
            out.append(Solid(o.name, o.shape, o.center, o.size, o.yaw))
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo[3], hi[3])`` of everything in the scene (solids and supports)."""
        pts = []
        for s in self.solids():
            r = 0.5 * math.hypot(s.size[0], s.size[1])
            pts.append([s.center[0] - r, s.center[1] - r, s.center[2] - s.size[2] / 2])
            pts.append([s.center[0] + r, s.center[1] + r, s.center[2] + s.size[2] / 2])
        if not pts:
            pts = [[-1, -1, 0], [1, 1, 1]]
        p = np.array(pts)
        return p.min(axis=0), p.max(axis=0)


# ----------------------------------------------------------------------------------------------------------
# primitive scene JSON
# ----------------------------------------------------------------------------------------------------------
SIDES = ("-y", "+x", "+y", "-x")  # order of rect_polygon's edges


def _num(x: Any, what: str, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"{what} must be a number, got {x!r}; fix the scene file")
    try:
        v = float(x)
    except OverflowError:  # an integer beyond the float range
        v = math.inf
    if not math.isfinite(v):
        raise InputError(f"{what} is {x!r}; give a finite number")
    if positive and v <= 0:
        raise InputError(f"{what} must be > 0, got {v}; fix the scene file")
    if nonneg and v < 0:
        raise InputError(f"{what} must be >= 0, got {v}; fix the scene file")
    return v


def _vec(x: Any, n: int, what: str, positive: bool = False) -> tuple[float, ...]:
    if not isinstance(x, (list, tuple)) or len(x) != n:
        raise InputError(f"{what} must be a list of {n} numbers, got {x!r}; fix the scene file")
    return tuple(_num(v, f"{what}[{i}]", positive=positive) for i, v in enumerate(x))


def _local_to_world(frame: tuple[float, float, float], u: float, v: float) -> tuple[float, float]:
    cx, cy, yaw = frame
    c, s = math.cos(yaw), math.sin(yaw)
    return cx + c * u - s * v, cy + s * u + c * v


def _furniture(d: dict, i: int, defaults: dict) -> tuple[Furniture, list[Surface]]:
    if not isinstance(d, dict):
        raise InputError(f"furniture[{i}] must be an object; fix the scene file")
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise InputError(f"furniture[{i}] has no \"name\"; give every piece of furniture a unique name")
    typ = d.get("type")
    if typ not in ("table", "box", "shelf", "chair"):
        raise InputError(f"furniture {name!r}: unknown type {typ!r}; use table, box, shelf or chair")
    pos = _vec(d.get("pos"), 2, f"furniture {name!r} pos")
    yaw = math.radians(_num(d.get("yaw_deg", 0.0), f"furniture {name!r} yaw_deg"))
    fric = d.get("friction")
    fric = None if fric is None else _num(fric, f"furniture {name!r} friction", nonneg=True)
    frame = (pos[0], pos[1], yaw)
    solids: list[Solid] = []
    surfaces: list[Surface] = []

    def box(u, v, z0, sx, sy, sz, tag):
        x, y = _local_to_world(frame, u, v)
        solids.append(Solid(name, "box", (x, y, z0 + sz / 2), (sx, sy, sz), yaw))

    def surf(sid, u, v, sx, sy, z, blocked):
        x, y = _local_to_world(frame, u, v)
        surfaces.append(Surface(sid, name, z, rect_polygon(x, y, sx, sy, yaw), np.array(blocked, bool),
                                (x, y, yaw), fric))

    if typ == "table":
        sx, sy = _vec(d.get("size"), 2, f"table {name!r} size", positive=True)
        h = _num(d.get("height", 0.75), f"table {name!r} height", positive=True)
        tt = _num(d.get("top_thickness", 0.03), f"table {name!r} top_thickness", positive=True)
        lw = _num(d.get("leg_width", 0.05), f"table {name!r} leg_width", positive=True)
        li = _num(d.get("leg_inset", 0.03), f"table {name!r} leg_inset", nonneg=True)
        if tt >= h:
            raise InputError(f"table {name!r}: top_thickness {tt} >= height {h}; make the top thinner")
        box(0, 0, h - tt, sx, sy, tt, "top")
        for su in (-1, 1):
            for sv in (-1, 1):
                box(su * (sx / 2 - li - lw / 2), sv * (sy / 2 - li - lw / 2), 0, lw, lw, h - tt, "leg")
        surf(name, 0, 0, sx, sy, h, [False] * 4)
        height = h
        open_default = SIDES
        seat = None
    elif typ == "box":
        sx, sy, sz = _vec(d.get("size"), 3, f"box {name!r} size", positive=True)
        box(0, 0, 0, sx, sy, sz, "body")
        surf(name, 0, 0, sx, sy, sz, [False] * 4)
        height = sz
        open_default = SIDES
        seat = None
    elif typ == "shelf":
        w, dep, H = _vec(d.get("size"), 3, f"shelf {name!r} size", positive=True)
        pt = _num(d.get("panel_thickness", 0.02), f"shelf {name!r} panel_thickness", positive=True)
        bt = _num(d.get("board_thickness", 0.02), f"shelf {name!r} board_thickness", positive=True)
        back = bool(d.get("back", True))
        boards = d.get("boards")
        if not isinstance(boards, list) or not boards:
            raise InputError(f"shelf {name!r}: \"boards\" must be a non-empty list of board heights")
        bz = [_num(b, f"shelf {name!r} boards[{k}]", positive=True) for k, b in enumerate(boards)]
        if any(b > H + 1e-6 for b in bz):
            raise InputError(f"shelf {name!r}: a board is above the shelf's height {H}; fix boards or size")
        if any(b2 <= b1 for b1, b2 in zip(bz, bz[1:], strict=False)):
            raise InputError(f"shelf {name!r}: boards must be listed from the bottom up, strictly increasing")
        if 2 * pt >= w:
            raise InputError(f"shelf {name!r}: panels ({pt} m each) wider than the shelf ({w} m)")
        inner_w = w - 2 * pt
        inner_d = dep - (pt if back else 0.0)
        v0 = -pt / 2 if back else 0.0
        for su in (-1, 1):
            box(su * (w / 2 - pt / 2), 0, 0, pt, dep, H, "side")
        if back:
            box(0, dep / 2 - pt / 2, 0, inner_w, pt, H, "back")
        for k, b in enumerate(bz):
            box(0, v0, max(b - bt, 0.0), inner_w, inner_d, min(bt, b), "board")
            below_top = b < H - 1e-3  # panels rise above this board: sides (and back) are walls
            blocked = [False, below_top, below_top and back, below_top]
            surf(f"{name}/{k}", 0, v0, inner_w, inner_d, b, blocked)
        height = H
        open_default = ("-y",)
        seat = None
    else:  # chair
        sx, sy = _vec(d.get("size"), 2, f"chair {name!r} size", positive=True)
        sh = _num(d.get("seat_height", 0.45), f"chair {name!r} seat_height", positive=True)
        bh = _num(d.get("back_height", 0.9), f"chair {name!r} back_height", positive=True)
        st, lw, bkt = 0.04, 0.04, 0.04
        box(0, 0, sh - st, sx, sy, st, "seat")
        for su in (-1, 1):
            for sv in (-1, 1):
                box(su * (sx / 2 - lw / 2), sv * (sy / 2 - lw / 2), 0, lw, lw, sh - st, "leg")
        if bh > sh:
            box(0, sy / 2 - bkt / 2, sh, sx, bkt, bh - sh, "back")
        surf(name, 0, -bkt / 2 if bh > sh else 0.0, sx, sy - (bkt if bh > sh else 0.0), sh,
             [False, False, bh > sh, False])
        height = max(sh, bh)
        open_default = SIDES
        seat = sh
    # first surface also answers to "<name>/0"
    sides = d.get("open_sides", list(open_default))
    if not isinstance(sides, list) or any(s not in SIDES for s in sides):
        raise InputError(f"furniture {name!r}: open_sides must list some of {list(SIDES)}")
    fx, fy = (d["size"][0], d["size"][1])
    fp = rect_polygon(pos[0], pos[1], float(fx), float(fy), yaw)
    f = Furniture(name, typ, tuple(solids), tuple(s.id for s in surfaces), fp, tuple(sides), height,
                  d.get("kind"), seat)
    return f, surfaces


def _object_top(o: ObjectSpec) -> Surface:
    x, y, z = o.center
    top = z + o.size[2] / 2
    if o.shape == "box":
        poly = rect_polygon(x, y, o.size[0], o.size[1], o.yaw)
    else:
        poly = circle_polygon(x, y, o.size[0] / 2)
    return Surface(o.name, o.name, top, poly, np.zeros(len(poly), bool), (x, y, o.yaw), o.friction,
                   on_object=True)


def parse_scene(data: Any, source: str = "", material_density: float = DEFAULT_DENSITY_KG_M3,
                material_friction: float = DEFAULT_FRICTION) -> SceneSpec:
    """Primitive scene JSON (a dict) -> ``SceneSpec``. Raises ``InputError`` with a one-line message."""
    if not isinstance(data, dict):
        raise InputError("a scene file must hold a JSON object with \"furniture\" and \"objects\"")
    name = str(data.get("name", Path(source).stem or "scene"))
    defaults = data.get("defaults", {}) or {}
    if not isinstance(defaults, dict):
        raise InputError("\"defaults\" must be an object like {\"density\": 700, \"friction\": 0.6}")
    dens0 = _num(defaults.get("density", material_density), "defaults.density", positive=True)
    fric0 = _num(defaults.get("friction", material_friction), "defaults.friction", nonneg=True)
    floor = data.get("floor", {}) or {}
    if not isinstance(floor, dict):
        raise InputError("\"floor\" must be an object like {\"friction\": 0.5}")
    floor_fric = _num(floor.get("friction", fric0), "floor.friction", nonneg=True)
    room = data.get("room")
    room_size = None
    room_walls = None
    if room is not None:
        if not isinstance(room, dict) or "size" not in room:
            raise InputError("\"room\" must be an object like {\"size\": [sx, sy]}")
        room_size = _vec(room["size"], 2, "room.size", positive=True)
        room_walls = room.get("walls")
        if room_walls is not None and not isinstance(room_walls, bool):
            raise InputError(f"room.walls must be true or false, got {room_walls!r}; fix the scene file")

    furn_in = data.get("furniture", [])
    objs_in = data.get("objects", [])
    if not isinstance(furn_in, list):
        raise InputError("\"furniture\" must be a list")
    if not isinstance(objs_in, list):
        raise InputError("\"objects\" must be a list")

    half = FLOOR_HALF_EXTENT if room_size is None else None
    fx, fy = (2 * half, 2 * half) if room_size is None else room_size
    surfaces: dict[str, Surface] = {
        FLOOR: Surface(FLOOR, FLOOR, 0.0, rect_polygon(0, 0, fx, fy, 0.0), np.zeros(4, bool), (0.0, 0.0, 0.0),
                       floor_fric, unbounded=True)
    }
    aliases: dict[str, str] = {}
    furniture = []
    names: set[str] = set()
    for i, d in enumerate(furn_in):
        f, surfs = _furniture(d, i, defaults)
        if f.name in names or f.name == FLOOR:
            raise InputError(f"the name {f.name!r} is used twice; names must be unique within a scene")
        names.add(f.name)
        furniture.append(f)
        for s in surfs:
            surfaces[s.id] = s
        aliases[f"{f.name}/0"] = surfs[0].id

    raw = {}
    for i, d in enumerate(objs_in):
        if not isinstance(d, dict):
            raise InputError(f"objects[{i}] must be an object; fix the scene file")
        n = d.get("name")
        if not isinstance(n, str) or not n:
            raise InputError(f"objects[{i}] has no \"name\"; give every object a unique name")
        if n in names or n in raw or n == FLOOR:
            raise InputError(f"the name {n!r} is used twice; names must be unique within a scene")
        raw[n] = d

    objects: dict[str, ObjectSpec] = {}
    visiting: set[str] = set()
    levels: dict[str, int] = {}  # objects in the stack from the furniture (or floor) up to this one

    def build(n: str) -> ObjectSpec:
        if n in objects:
            return objects[n]
        if n in visiting:
            raise InputError(f"object {n!r} is part of a support cycle; "
                             "a stack must end on furniture or floor")
        if len(visiting) >= MAX_STACK:
            raise InputError(f"object {n!r} is in a stack of more than {MAX_STACK} objects; split the stack")
        visiting.add(n)
        d = raw[n]
        shape = d.get("shape")
        if shape == "cylinder":
            r = _num(d.get("radius"), f"object {n!r} radius", positive=True)
            h = _num(d.get("height"), f"object {n!r} height", positive=True)
            size = (2 * r, 2 * r, h)
            vol = math.pi * r * r * h
            cd = 0.9
        elif shape == "box":
            size = _vec(d.get("size"), 3, f"object {n!r} size", positive=True)
            vol = size[0] * size[1] * size[2]
            cd = 1.05
        elif shape == "sphere":
            r = _num(d.get("radius"), f"object {n!r} radius", positive=True)
            size = (2 * r, 2 * r, 2 * r)
            vol = 4.0 / 3.0 * math.pi * r ** 3
            cd = 0.47  # a smooth ball below the drag crisis
        else:
            raise InputError(f"object {n!r}: unknown shape {shape!r}; use box, cylinder or sphere")
        sup = d.get("support")
        if not isinstance(sup, str):
            raise InputError(f"object {n!r} has no \"support\"; "
                             "name a furniture surface, 'floor' or an object")
        sup = aliases.get(sup, sup)
        if sup in raw and raw[sup].get("shape") == "sphere":
            raise InputError(f"object {n!r} rests on {sup!r}, a sphere, which has no top face to hold it; "
                             f"give it another support")
        if sup in raw:
            s = _object_top(build(sup))
        elif sup in surfaces:
            s = surfaces[sup]
        else:
            raise InputError(f"object {n!r}: its support {sup!r} does not exist; name a furniture surface "
                             f"(e.g. 'table' or 'shelf/2'), 'floor' or another object")
        at = _vec(d.get("at", [0.0, 0.0]), 2, f"object {n!r} at")
        x, y = _local_to_world(s.frame, *at) if not s.unbounded else at
        # no part of its footprint is farther from its centre than this
        reach = math.hypot(size[0], size[1]) / 2 if shape == "box" else size[0] / 2
        if not s.unbounded and not inside_convex(s.polygon, np.array([[x, y]]), margin=-reach)[0]:
            lo, hi = s.polygon.min(axis=0), s.polygon.max(axis=0)
            raise InputError(f"object {n!r} at {tuple(at)} does not touch its support {sup!r} (whose top "
                             f"spans x {lo[0]:.3g}..{hi[0]:.3g}, y {lo[1]:.3g}..{hi[1]:.3g} m in the room); "
                             f"give \"at\" as an offset from the support's centre, in its frame")
        # yaw, like "at", is in the support's frame (checked against the oracle's settled poses)
        yaw = math.radians(_num(d.get("yaw_deg", 0.0), f"object {n!r} yaw_deg")) + s.frame[2]
        z = s.z + size[2] / 2
        dens = _num(d.get("density", dens0), f"object {n!r} density", positive=True)
        mass = d.get("mass")
        mass = None if mass is None else _num(mass, f"object {n!r} mass", positive=True)
        fr = _num(d.get("friction", fric0), f"object {n!r} friction", nonneg=True)
        cdv = _num(d.get("cd", cd), f"object {n!r} cd", nonneg=True)
        o = ObjectSpec(n, shape, tuple(size), (x, y, z), (x, y, z), yaw, s.id, vol, dens, mass, fr, cdv,
                       d.get("kind"))
        if s.on_object:
            surfaces.setdefault(s.id, s)
        levels[n] = levels.get(sup, 0) + 1
        if levels[n] > MAX_STACK:
            raise InputError(f"object {n!r} is in a stack of more than {MAX_STACK} objects; split the stack")
        objects[n] = o
        visiting.discard(n)
        return o

    for n in raw:
        build(n)
    # tops of objects that support others were added lazily; keep a stable order
    ordered = [objects[n] for n in raw]
    return SceneSpec(name, list(surfaces.values()), furniture, ordered, room_size, room_walls, floor_fric,
                     source=source)


def load_scene_json(path: str | Path, **kw) -> SceneSpec:
    try:
        data = read_parsed(path, json.loads, "JSON")
    except RecursionError:  # json.loads of '[[[[...' nested 100000 deep
        raise InputError(f"{path}: JSON nested too deeply to read; fix the file") from None
    return parse_scene(data, source=str(Path(path)), **kw)

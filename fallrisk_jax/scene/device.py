"""``SceneSpec`` (host) -> ``Scene`` (device pytree): object table, support surfaces, voxel occupancy.

The one explicit host -> device step.  Objects are padded to a static ``K`` with a ``valid`` mask, surfaces to
``Ns`` with ``P`` half-planes each; the occupancy grid is computed by a jitted JAX rasteriser
(``scene.raster.occupancy_from_solids``) so batches of scenes share one compile when padded to common shapes.

Label grid convention: ``-1`` empty, ``0..K-1`` object index, ``K + f`` furniture ``f``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fallrisk_jax.config import Config
from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import halfplanes
from fallrisk_jax.scene.raster import (  # noqa: F401 (re-exported: the rasteriser's public names)
    BOX,
    CYLINDER,
    EMPTY,
    SPHERE,
    Solids,
    _finish,
    _grids,
    _paint_slot,
    _zero_codes,
    occupancy_from_solids,
    raster_groups,
    raster_window,
)
from fallrisk_jax.scene.spec import SceneSpec
from fallrisk_jax.scene.walls import wall_edges, walls_on

Array = jax.Array
SHAPE_CODES = {"box": BOX, "cylinder": CYLINDER, "sphere": SPHERE}
FAR = 1.0e3  # metres: "no edge in this direction" (the floor, walls)


class Objects(NamedTuple):
    """Object table, padded to K. Lengths in metres, engine frame (z up, floor z = 0)."""

    valid: Array  # [K] bool
    shape: Array  # [K] int32: 0 box, 1 cylinder, 2 sphere
    half: Array  # [K, 3] half extents along the object's own x, y, z (cylinder: r, r, h/2; sphere: r, r, r)
    yaw: Array  # [K] rad
    center: Array  # [K, 3] primitive centre
    com: Array  # [K, 3] centre of mass
    base_z: Array  # [K] height of the resting face
    mass: Array  # [K] kg, ``ObjectSpec.base_mass`` (``physics.object_mass`` applies Params.mass_scale)
    friction: Array  # [K]
    cd: Array  # [K] drag coefficient
    support: Array  # [K] int32 index into Surfaces
    support_label: Array  # [K] int32 label of the support's owner in the label grid
    parent: Array  # [K] int32: the object it rests on (the support graph), EMPTY on furniture or the floor


class Surfaces(NamedTuple):
    """Support surfaces as convex polygons in half-plane form ``n . x <= b``, padded to Ns x P."""

    valid: Array  # [Ns] bool
    normal: Array  # [Ns, P, 2] outward unit normals
    offset: Array  # [Ns, P] b
    blocked: Array  # [Ns, P] bool: a wall on this edge
    z: Array  # [Ns] top height
    unbounded: Array  # [Ns] bool (the floor)
    landing: Array  # [Ns] bool: may catch a falling object (furniture surfaces and the floor)


class Grid(NamedTuple):
    occupancy: Array  # [X, Y, Z] float32 in {0, 1}
    labels: Array  # [X, Y, Z] int32
    origin: Array  # [3] corner of voxel (0, 0, 0)
    voxel_size: Array  # [] metres


class Scene(NamedTuple):
    objects: Objects
    surfaces: Surfaces
    grid: Grid
    # the primitives the grid is painted from (the wind's shelter rays are cast against them exactly);
    # None in a Scene built by hand without them
    solids: Solids | None = None


class Shapes(NamedTuple):
    """Static padded sizes of a scene (hashable: part of the jit cache key)."""

    K: int
    Ns: int
    P: int
    Q: int
    grid: tuple[int, int, int]


def _halfplanes(poly: np.ndarray, P: int) -> tuple[np.ndarray, np.ndarray]:
    """``geom2d.halfplanes`` padded to ``P`` edges (the last edge repeated)."""
    n, b = halfplanes(poly)
    if len(n) > P:
        raise ValueError(f"support polygon has {len(n)} edges > P={P}")
    pad = P - len(n)
    return (np.concatenate([n, np.repeat(n[-1:], pad, 0)]), np.concatenate([b, np.repeat(b[-1:], pad)]))


def needed_shapes(spec: SceneSpec, cfg: Config) -> Shapes:
    """The smallest padded sizes for one scene (grid rounded up to ``grid.round_cells``)."""
    lo, hi = grid_bounds(spec, cfg)
    vs = cfg.grid.voxel_size_m
    r = cfg.grid.round_cells
    dims = tuple(int(math.ceil(math.ceil((hi[i] - lo[i]) / vs) / r) * r) for i in range(3))
    check_cells(dims, cfg, f"scene {spec.name!r}")
    return Shapes(
        K=max(1, len(spec.objects)),
        Ns=max(1, len(spec.surfaces)),
        P=max(4, max(len(s.polygon) for s in spec.surfaces)),
        Q=max(1, len(spec.solids())),
        grid=dims,
    )


def check_cells(dims: tuple[int, int, int], cfg: Config, what: str) -> int:
    """The cell count of a ``dims`` grid; an ``InputError`` (before anything is allocated) past
    ``grid.max_cells``, naming the settings that shrink it."""
    n = math.prod(dims)
    if n > cfg.grid.max_cells:
        raise InputError(
            f"{what}: its voxel grid {dims[0]}x{dims[1]}x{dims[2]} = {n:.3g} cells "
            f"(~{4 * n / 1e9:.3g} GB per grid) exceeds grid.max_cells = {cfg.grid.max_cells:.3g}; "
            f"raise grid.voxel_size_m (now {cfg.grid.voxel_size_m:g} m), crop the scan, "
            f"or raise grid.max_cells if the memory is there")
    return n


def stack_parents(spec: SceneSpec, cfg: Config) -> list[int]:
    """Each object's parent in the support graph: the index of the object it rests on, ``EMPTY`` on
    furniture or the floor. A stack of more than ``cfg.risk.max_stack_depth`` objects is an ``InputError``
    (the risk stage carries falls up a stack that many levels, a static bound)."""
    index = {o.name: i for i, o in enumerate(spec.objects)}
    owners = {s.id: s.owner for s in spec.surfaces if s.on_object}
    parent = [index.get(owners.get(o.support, ""), EMPTY) for o in spec.objects]
    for i, o in enumerate(spec.objects):
        depth, j = 1, parent[i]
        while j != EMPTY and depth <= len(parent):
            depth, j = depth + 1, parent[j]
        if depth > cfg.risk.max_stack_depth:
            raise InputError(f"object {o.name!r} tops a stack of {depth} objects, more than "
                             f"risk.max_stack_depth = {cfg.risk.max_stack_depth}; raise it "
                             f"(--set risk.max_stack_depth={depth})")
    return parent


def _own_box(spec: SceneSpec, cfg: Config, own: Shapes) -> tuple[np.ndarray, np.ndarray]:
    """The xy box of the scene's own (unpadded) grid: padding for a batch adds cells beyond it."""
    lo, _ = grid_bounds(spec, cfg)
    return lo[:2], lo[:2] + np.asarray(own.grid[:2]) * cfg.grid.voxel_size_m


def _clip_floor(poly: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """An axis-aligned floor rectangle (the room, or the unbounded floor's square) cut to ``box``, so the
    walkable floor (``human.field``) ends where the scene's own grid ends, however far a batch pads it."""
    plo, phi = poly.min(axis=0), poly.max(axis=0)
    if len(poly) != 4 or not np.all(np.isclose(poly, plo) | np.isclose(poly, phi)):
        return poly  # not an axis-aligned rectangle: left as it is
    lo, hi = np.maximum(plo, box[0]), np.minimum(phi, box[1])
    if np.any(hi <= lo):
        return poly
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def common_shapes(shapes: list[Shapes]) -> Shapes:
    return Shapes(*(max(getattr(s, f) for s in shapes) for f in ("K", "Ns", "P", "Q")),
                  tuple(max(s.grid[i] for s in shapes) for i in range(3)))


def grid_bounds(spec: SceneSpec, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = spec.bounds()
    m = cfg.grid.margin_m
    if spec.room_size is not None:
        rx, ry = spec.room_size
        lo = np.minimum(lo, [-rx / 2, -ry / 2, 0.0])
        hi = np.maximum(hi, [rx / 2, ry / 2, 0.0])
    lo = np.array([lo[0] - m, lo[1] - m, 0.0])
    hi = np.array([hi[0] + m, hi[1] + m, max(hi[2] + m, cfg.grid.max_height_m)])
    return lo, hi


class HostScene(NamedTuple):
    """A scene padded on the host (numpy leaves), before its occupancy grid is rasterised: small to pickle
    (a process pool's workers build these; ``to_device`` finishes them where the device is)."""

    objects: Objects  # numpy leaves
    surfaces: Surfaces  # numpy leaves
    solids: Solids  # numpy leaves
    origin: np.ndarray  # [3]
    voxel_size: np.ndarray  # []
    dims: tuple[int, int, int]
    # cells any solid fits in (``raster_window``), a static size; None: not planned yet (``host_scene`` with
    # ``raster=False``: the painting is planned where the grid is painted, ``raster_plan``)
    window: tuple[int, int, int] | None
    # the solids painted in groups (``raster_groups``): group g's solids in ``windows[g]`` cells; empty: all
    # in ``window``
    windows: tuple[tuple[int, int, int], ...] = ()
    group: np.ndarray | None = None  # [Q] int32 each solid's group


def raster_plan(host: HostScene, voxel_size: float | None = None
                ) -> tuple[tuple[int, int, int], np.ndarray | None, tuple[tuple[int, int, int], ...] | None]:
    """``(window, group, windows)`` the rasteriser paints ``host``'s solids with (``raster_window``,
    ``raster_groups``; ``group`` and ``windows`` None: every solid in ``window``), planned now when
    ``host_scene`` left it out (for ``voxel_size`` metres: default the scene's own, as the device holds
    it)."""
    if host.window is None:
        q = int(np.sum(host.solids.valid))  # valid solids come first
        half = np.asarray(host.solids.half)[:q]
        vs = float(host.voxel_size) if voxel_size is None else voxel_size
        windows, group = raster_groups(half, vs, host.dims)
        group = np.concatenate([group, np.zeros(len(host.solids.valid) - q, np.int32)])
        return raster_window(half, vs, host.dims), group, windows
    return host.window, host.group if host.windows else None, host.windows or None


def build_scene(spec: SceneSpec, cfg: Config, shapes: Shapes | None = None, dtype=jnp.float32) -> Scene:
    """Host -> device. ``shapes`` pads to common sizes for batching (default: this scene's own)."""
    return to_device(host_scene(spec, cfg, shapes, dtype))


def to_device(host: HostScene) -> Scene:
    """``HostScene`` -> device ``Scene``: its arrays moved, its occupancy grid rasterised (jitted)."""
    objects, surfaces, sol, origin, vs = jax.device_put(
        (host.objects, host.surfaces, host.solids, host.origin, host.voxel_size))
    occ, labels = _raster(host, sol, origin, vs)
    return Scene(objects, surfaces, Grid(occ, labels, origin, vs), sol)


def _raster(host: HostScene, solids=None, origin=None, voxel_size=None):
    """``occupancy_from_solids`` of a ``HostScene``: in its window groups when it has them."""
    solids, origin = (host.solids, host.origin) if solids is None else (solids, origin)
    voxel_size = host.voxel_size if voxel_size is None else voxel_size
    window, group, windows = raster_plan(host)
    if windows:
        return occupancy_from_solids(solids, origin, voxel_size, host.dims, window, group, windows)
    return occupancy_from_solids(solids, origin, voxel_size, host.dims, window)


class StackedCodes(NamedTuple):
    """A chunk of equally padded scenes on the device with their grids still as painted codes
    (``[B, X, Y, Z]`` int32): ``stacked_scene`` turns it into the stacked ``Scene`` inside a jitted program,
    where XLA computes only the grid cells the fields read (``batch.stream``; ``stack_to_device`` writes
    both grids out whole)."""

    objects: Objects
    surfaces: Surfaces
    codes: Array
    origin: Array
    voxel_size: Array
    solids: Solids  # stacked: the wind's shelter rays are cast against them


def stack_codes(hosts: list[HostScene]) -> StackedCodes:
    """Equally padded ``HostScene``s -> ``StackedCodes``: the tables in one transfer, each scene painted
    into its slot of one buffer (a chunk's padding copies too: cheaper than gathering them from one slot)."""
    tables = jax.tree_util.tree_map(lambda *x: np.stack(x),
                                    *[(h.objects, h.surfaces, h.solids) for h in hosts])
    origin = np.stack([h.origin for h in hosts])
    vs = np.stack([h.voxel_size for h in hosts])
    (objects, surfaces, solids), origin, vs = jax.device_put((tables, origin, vs))
    codes = _zero_codes(len(hosts), hosts[0].dims)
    for i, h in enumerate(hosts):
        codes = _paint_slot(codes, np.int32(i), h.solids, h.origin, h.voxel_size, h.dims, *raster_plan(h))
    return StackedCodes(objects, surfaces, codes, origin, vs, solids)


def stacked_scene(s: StackedCodes) -> Scene:
    """The stacked ``Scene`` of ``StackedCodes`` (traceable: inside a jitted program the grids are computed
    where they are read)."""
    occ, labels = _grids(s.codes, s.origin.dtype)
    return Scene(s.objects, s.surfaces, Grid(occ, labels, s.origin, s.voxel_size), s.solids)


def _pad_solids(s: Solids, Q: int) -> Solids:
    """``s`` padded to ``Q`` rows as ``host_scene`` pads them (zeros: not valid)."""
    n = len(s.valid)
    if n == Q:
        return s
    return Solids(*(np.concatenate([x, np.zeros((Q - n,) + x.shape[1:], x.dtype)]) for x in s))


def stack_tables(hosts: list[HostScene]) -> Scene:
    """``HostScene``s with equal object and surface tables (``batch.buckets.score_key`` without the grid)
    -> one stacked device ``Scene`` without grids, in one transfer, for fields that never read the grids
    (``engine.pipeline.reads_grid``): the solids padded to the largest count among them, the occupancy and
    labels one empty cell a scene (nothing is painted; the scenes' grid sizes may differ), origin and voxel
    size each scene's own."""
    Q = max(len(h.solids.valid) for h in hosts)
    tables = jax.tree_util.tree_map(lambda *x: np.stack(x),
                                    *[(h.objects, h.surfaces, _pad_solids(h.solids, Q)) for h in hosts])
    origin = np.stack([h.origin for h in hosts])
    vs = np.stack([h.voxel_size for h in hosts])
    occ = np.zeros((len(hosts), 1, 1, 1), origin.dtype)
    labels = np.full((len(hosts), 1, 1, 1), EMPTY, np.int32)
    objects, surfaces, solids, grid = jax.device_put((*tables, Grid(occ, labels, origin, vs)))
    return Scene(objects, surfaces, grid, solids)


def stack_to_device(hosts: list[HostScene]) -> Scene:
    """Equally padded ``HostScene``s -> one stacked device ``Scene`` (leading axis: the list), the same
    arrays as ``stack_scenes([to_device(h) for h in hosts])`` in one transfer of the tables: each scene's
    occupancy is rasterised alone (the one rasteriser: the grids are bit for bit those of ``build_scene``)."""
    s = stack_codes(hosts)
    occ, labels = _finish(s.codes, s.origin.dtype)
    return Scene(s.objects, s.surfaces, Grid(occ, labels, s.origin, s.voxel_size), s.solids)


def host_scene(spec: SceneSpec, cfg: Config, shapes: Shapes | None = None, dtype=jnp.float32,
               raster: bool = True) -> HostScene:
    """The host half of ``build_scene``: every array padded to ``shapes`` (numpy, ``dtype``). With
    ``raster=False`` the rasteriser's windows are not planned (``window`` None): for a scene whose grids
    may never be painted (``stack_tables``); ``to_device`` and ``stack_codes`` plan them when they paint."""
    own = needed_shapes(spec, cfg)
    shapes = own if shapes is None else shapes
    check_cells(shapes.grid, cfg, f"scene {spec.name!r} padded for its batch")
    if any(getattr(own, f) > getattr(shapes, f) for f in ("K", "Ns", "P", "Q")) or any(
            a > b for a, b in zip(own.grid, shapes.grid, strict=True)):
        raise ValueError(f"scene {spec.name!r} needs {own}, more than the padding {shapes}")
    K, Ns, P, Q = shapes.K, shapes.Ns, shapes.P, shapes.Q
    sid = {s.id: i for i, s in enumerate(spec.surfaces)}
    oid = {o.name: i for i, o in enumerate(spec.objects)}
    fid = {f.name: i for i, f in enumerate(spec.furniture)}

    def owner_label(owner: str) -> int:
        if owner in oid:
            return oid[owner]
        if owner in fid:
            return K + fid[owner]
        return EMPTY - 1  # the floor: label -2 never appears in the grid

    # objects
    o = spec.objects
    n = len(o)
    pad = K - n

    def arr(vals, fill, dt=np.float64):
        a = np.asarray(vals, dt) if n else np.zeros((0,) + np.shape(fill), dt)
        if not pad:
            return a
        return np.concatenate([a, np.broadcast_to(np.asarray(fill, dt), (pad,) + np.shape(fill))])

    objects = Objects(
        valid=np.asarray(arr([True] * n, False, bool)),
        shape=np.asarray(arr([SHAPE_CODES[x.shape] for x in o], 0, np.int32)),
        half=np.asarray(arr([[s / 2 for s in x.size] for x in o], [0.05, 0.05, 0.05]), dtype),
        yaw=np.asarray(arr([x.yaw for x in o], 0.0), dtype),
        center=np.asarray(arr([x.center for x in o], [0.0, 0.0, 0.05]), dtype),
        com=np.asarray(arr([x.com for x in o], [0.0, 0.0, 0.05]), dtype),
        base_z=np.asarray(arr([x.center[2] - x.size[2] / 2 for x in o], 0.0), dtype),
        mass=np.asarray(arr([x.base_mass for x in o], 1e-3 * cfg.material.density_kg_m3), dtype),  # pad: 1 l
        friction=np.asarray(arr([x.friction for x in o], cfg.material.friction), dtype),
        cd=np.asarray(arr([x.cd for x in o], 1.0), dtype),
        support=np.asarray(arr([sid[x.support] for x in o], 0, np.int32)),
        support_label=np.asarray(arr([owner_label(spec.surface(x.support).owner) for x in o], -2, np.int32)),
        parent=np.asarray(arr(stack_parents(spec, cfg), EMPTY, np.int32)),
    )

    # surfaces
    normals, offsets, blocked = [], [], []
    own_box = _own_box(spec, cfg, own)
    walls = walls_on(spec, cfg)
    for s in spec.surfaces:
        nrm, b = _halfplanes(_clip_floor(s.polygon, own_box) if s.unbounded else s.polygon, P)
        bl = np.asarray(s.blocked, bool)
        if walls and not s.unbounded:
            bl = bl | wall_edges(s.polygon, spec.room_size, cfg.physics.wall_gap_m)
        bl = np.concatenate([bl, np.repeat(bl[-1:], P - len(bl))])
        if s.unbounded:
            b = b + FAR  # the floor is never left
            bl = np.zeros(P, bool)
        normals.append(nrm)
        offsets.append(b)
        blocked.append(bl)
    ns = len(spec.surfaces)
    spad = Ns - ns
    surfaces = Surfaces(
        valid=np.asarray(np.r_[np.ones(ns, bool), np.zeros(spad, bool)]),
        normal=np.asarray(np.concatenate([np.array(normals), np.tile([[1.0, 0.0]], (spad, P, 1))]), dtype),
        offset=np.asarray(np.concatenate([np.array(offsets), np.full((spad, P), -FAR)]), dtype),
        blocked=np.asarray(np.concatenate([np.array(blocked), np.zeros((spad, P), bool)])),
        z=np.asarray(np.r_[[s.z for s in spec.surfaces], np.zeros(spad)], dtype),
        unbounded=np.asarray(np.r_[[s.unbounded for s in spec.surfaces], np.zeros(spad, bool)]),
        landing=np.asarray(np.r_[[not s.on_object for s in spec.surfaces], np.zeros(spad, bool)]),
    )

    # occupancy
    solids = spec.solids()
    q = len(solids)
    qpad = Q - q
    sol = Solids(
        valid=np.asarray(np.r_[np.ones(q, bool), np.zeros(qpad, bool)]),
        kind=np.asarray(np.r_[[SHAPE_CODES[s.kind] for s in solids], np.zeros(qpad)]
                         .astype(np.int32)),
        center=np.asarray(np.concatenate([np.array([s.center for s in solids]).reshape(-1, 3),
                                           np.zeros((qpad, 3))]), dtype),
        half=np.asarray(np.concatenate([np.array([s.size for s in solids]).reshape(-1, 3) / 2,
                                         np.zeros((qpad, 3))]), dtype),
        yaw=np.asarray(np.r_[[s.yaw for s in solids], np.zeros(qpad)], dtype),
        label=np.asarray(np.r_[[owner_label(s.owner) for s in solids], np.zeros(qpad)].astype(np.int32)),
        priority=np.asarray(np.r_[[1 if s.owner in oid else 0 for s in solids], np.zeros(qpad)]
                             .astype(np.int32)),
    )
    lo, _ = grid_bounds(spec, cfg)
    host = HostScene(objects, surfaces, sol, np.asarray(lo, dtype), np.asarray(cfg.grid.voxel_size_m, dtype),
                     tuple(shapes.grid), None)
    if not raster:
        return host
    window, group, windows = raster_plan(host, cfg.grid.voxel_size_m)
    return host._replace(window=window, windows=windows or (), group=group)

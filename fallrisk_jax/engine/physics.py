"""Intuitive physics (the seed's section IV): impact work, energy barriers and released energy.

All functions are pure jnp, per object and per horizontal direction ``u_d`` (``directions(D)``), and are
vmapped over objects by their callers.  Units: kg, m, s, J.

* ``impact_work``: eq. 5-6 generalised with restitution ``e`` and split into translation and rotation by where
  the blow lands relative to the centre of mass (horizontal impulse; vertical components ignored).
* ``object_geometry``: the per-direction quantities the barriers need (tip lever ``d``, COM height ``h``,
  distance ``s`` the COM must slide to leave its support, whether that edge is a wall, what it falls onto).
* ``barriers``: tipping ``m g (sqrt(d^2 + h^2) - h)`` and sliding ``mu m g s``.
* A ball (``SPHERE``) touches its support at one point: it has no edge to tip about (no tipping barrier to
  cross, none to release), and it rolls instead of sliding: its "sliding" barrier is rolling resistance,
  ``c_rr m g s``, and a push that would give a block kinetic energy ``E`` gives the rolling ball
  ``mobility x E`` of it, ``mobility = m / (m + I / r^2) = 5/7`` for a solid ball (rotation takes the rest).
* ``release``: ``m g x`` the drop when it leaves its support; ``m g (h - d)^+`` when it only topples; whether
  a toppled object lands off its support (along ``u_d``: the edge within its centre of percussion about the
  pivot, ``d + rho_O^2 / h``), or (a cylinder on its side) can roll off it.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from fallrisk_jax.config import PhysicsConfig
from fallrisk_jax.engine.params import Params
from fallrisk_jax.scene.device import BOX, CYLINDER, FAR, SPHERE, Objects, Scene, Surfaces

Array = jax.Array
EPS = 1e-9
SOLID_BALL_MOBILITY = 5.0 / 7.0  # m / (m + I / r^2) with I = 2/5 m r^2


def safe_sqrt(x: Array) -> Array:
    """sqrt with a finite gradient at 0 (double-where, jax-md style)."""
    pos = x > EPS
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def smooth_abs(x: Array, eps: float = 1e-4) -> Array:
    return jnp.sqrt(x * x + eps * eps) - eps


def directions(n: int, dtype=jnp.float32) -> Array:
    """``[n, 2]`` unit vectors at angles ``2 pi d / n`` from +x toward +y."""
    t = jnp.arange(n, dtype=dtype) * (2 * jnp.pi / n)
    return jnp.stack([jnp.cos(t), jnp.sin(t)], axis=-1)


def per_open_side(p: Array, open_: Array) -> Array:
    """``[K, D]``: a toppled cylinder's chance ``p`` (both rolling sides' shares summed, capped at 1) of
    rolling off a side, as a ``Load.agitation``: over the share of its two rolling sides (``+-90 deg`` of
    ``u_d``) that are open (``open_ [K, D]`` in [0, 1]), which ``Release.roll_off`` already multiplies in; 0
    with no open side. The earthquake's and the wind's ``lying_roll_off`` both end here."""
    D = open_.shape[1]
    n_open = jnp.roll(open_, -(D // 4), axis=1) + jnp.roll(open_, D // 4, axis=1)
    p = jnp.minimum(p, 1.0)
    return jnp.where(n_open > 0, jnp.minimum(p / jnp.maximum(0.5 * n_open, 1e-9), 1.0), 0.0)


# ------------------------------------------------------------------------------------------------ impacts
def impact_work(m_limb: Array, speed: Array, m_obj: Array, lever: Array, inertia: Array,
                restitution: Array) -> tuple[Array, Array]:
    """Work a horizontal blow delivers to a free rigid object: ``(W_trans, W_rot)`` in J.

    A limb of mass ``m_limb`` at ``speed`` hits the object ``lever`` metres above (> 0) or below (< 0) its
    centre of mass; the object's horizontal inertia there is ``1/m_eff = 1/m + lever^2 / I`` (``inertia``:
    moment of inertia about a horizontal axis through the COM).  The impulse is
    ``J = (1 + e) speed / (1/m_limb + 1/m_eff)``; the object gets ``J^2 / 2m`` of translation and
    ``(J lever)^2 / 2I`` of rotation.  With ``lever = 0`` and ``e = 1`` this is the paper's eq. 6,
    ``W = 2 m1^2 m2 u^2 / (m1 + m2)^2`` (``1/2 m u^2`` for equal masses).  A blow above the COM tips the
    object away from the limb, one below tips it toward the limb.
    """
    inv_eff = 1.0 / m_obj + lever * lever / inertia
    j = (1.0 + restitution) * speed / (1.0 / m_limb + inv_eff)
    return j * j / (2.0 * m_obj), (j * lever) ** 2 / (2.0 * inertia)


def pulse_excess_velocity(a: Array, a_crit: Array, half_period: Array) -> Array:
    """``integral (a sin(pi t / T) - a_crit)^+ dt`` over one half-sine pulse of duration ``T`` (m/s).

    Closed form ``(2T/pi) (sqrt(a^2 - a_c^2) - a_c acos(a_c / a))`` for ``a > a_c``, else 0; smooth, with
    NaN-free gradients at the threshold.
    """
    r = jnp.clip(a_crit / jnp.maximum(a, EPS), 0.0, 1.0)
    root = safe_sqrt(1.0 - r * r)
    acos = jnp.arctan2(root, r)
    return (2.0 * half_period / jnp.pi) * a * jnp.maximum(root - r * acos, 0.0)


def _sinhc(x: Array) -> Array:
    """``sinh(x) / x`` (1 at 0), accurate for small ``x``."""
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 + x * x / 6.0, jnp.sinh(xs) / xs)


def rocking_pulse_ratio(a: Array, d: Array, h: Array, half_period: Array, rho2: Array, gravity: float
                        ) -> Array:
    """Share of its tipping barrier that one half-sine ground pulse ``a sin(pi t / T)`` gives a rigid block
    resting on a pivot edge (Housner's rocking block), dimensionless (>= 1: it goes over).

    ``d``, ``h``: the COM's horizontal lever and height over the pivot edge (``R = sqrt(d^2 + h^2)``,
    ``alpha = atan(d / h)``), ``rho2 = I_O / m`` (squared radius of gyration about the edge).  Lifted
    (``theta > 0``) the block obeys, linearised, ``I_O theta'' = m h (a(t) - a_c) + m g R theta``: the
    ground's inertial load beyond the uplift threshold ``a_c = g d / h`` tips it, and as it tilts its COM
    moves over the pivot, so the restoring moment falls (``+ m g R theta``: a negative stiffness, rate
    ``p = sqrt(g R / rho2)``).  From rest at the uplift time ``t0`` (``a sin(pi t0 / T) = a_c``) the response
    to the end of the pulse is closed form (``theta = c1 sin(w t) + a_c / p^2`` plus ``cosh``/``sinh`` in
    ``p (t - t0)``).  Returned: the energy the block then holds, kinetic ``1/2 I_O theta'^2`` plus the exact
    rise of its COM ``m g (h cos theta + d sin theta - h)`` (``theta`` held at ``alpha`` past the crest), over
    the exact barrier ``m g (R - h)`` (``barriers``).  Counting only the velocity the excess acceleration
    builds at ``theta = 0`` (``pulse_excess_velocity``) misses both the climb during the pulse and the loss
    of restoring moment, and under-rates the overturning of slender blocks by pulses longer than ``1 / p``
    several times over.
    """
    g = gravity
    a_crit = g * d / h
    R = jnp.sqrt(d * d + h * h)
    p2 = g * R / rho2
    b = h / rho2
    w = jnp.pi / half_period
    r = jnp.clip(a_crit / jnp.maximum(a, EPS), 0.0, 1.0)
    root = safe_sqrt(1.0 - r * r)  # cos(w t0)
    t0 = jnp.arctan2(r, root) / w
    p = jnp.sqrt(jnp.maximum(p2, EPS))
    # theta_p = b (c1 sin(w t) + a_c / p^2)
    c1 = -a / (w * w + p2)
    dth0 = c1 * w * root  # theta_p'(t0) / b
    # homogeneous part from rest at t0: -theta_p(t0) cosh(p tau) - theta_p'(t0) sinh(p tau) / p, written so
    # that the large a_c / p^2 of a slow block cancels analytically (1 - cosh x = -2 sinh^2(x / 2))
    tau = half_period - t0
    pt = jnp.minimum(p * tau, 30.0)  # e^30: far past any barrier, still finite squared in float32
    ch, sh = jnp.cosh(pt), jnp.sinh(pt)
    sh_p = tau * _sinhc(pt)  # sinh(p tau) / p
    half = 0.5 * tau * _sinhc(0.5 * pt)  # sinh(p tau / 2) / p
    theta = b * (-2.0 * a_crit * half * half - c1 * r * ch - dth0 * sh_p)  # at t = T (sin = 0)
    omega = b * (-c1 * r * p * sh - a_crit * sh_p - dth0 * ch - c1 * w)  # cos(w T) = -1
    th = jnp.clip(theta, 0.0, jnp.arctan2(d, h))
    climbed = g * (h * jnp.cos(th) + d * jnp.sin(th) - h)
    ratio = (0.5 * rho2 * omega * omega + climbed) / jnp.maximum(g * (R - h), EPS)
    return jnp.where(r < 1.0, ratio, 0.0)


# ------------------------------------------------------------------------------------------------ geometry
class Geometry(NamedTuple):
    """Per object (``[K]``) and per direction (``[K, D]``) mechanics inputs."""

    mass: Array  # [K] kg
    friction: Array  # [K] coefficient of the force resisting motion on the support: friction or ball c_rr
    h: Array  # [K] COM height above the resting face
    inertia: Array  # [K] moment of inertia about a horizontal axis through the COM (kg m^2)
    z_com: Array  # [K]
    rest_h: Array  # [K] COM height of the object lying on the floor after a fall (its smallest half extent)
    d_tip: Array  # [K, D] horizontal COM-to-pivot distance when tipping toward u_d
    s_exit: Array  # [K, D] distance the COM travels along u_d before it is over the support's edge
    wall: Array  # [K, D] bool: that edge is a wall (cannot leave this way)
    drop_z: Array  # [K, D] height of the surface it lands on when it leaves toward u_d
    width: Array  # [K, D] object width seen along u_d
    height: Array  # [K] object height
    area: Array  # [K, D] area facing u_d (drag): width x height, a ball's disc pi r^2
    rolls: Array  # [K] bool: an upright cylinder, which rolls freely once it lies on its side
    ball: Array  # [K] bool: a sphere (no tipping; it rolls on its support)
    mobility: Array  # [K] share of a push's kinetic energy that moves the COM along the support (ball 5/7)
    # [K, D] how far past the support's edge the COM lands when it topples toward u_d (< 0: it stays on), and
    # whether that side is a wall; None: measured along u_d (d + h - s, wall)
    tip_reach: Array | None = None
    tip_wall: Array | None = None
    # [K, D] how far along u_d from where the COM starts a body toppling toward u_d still carries over the
    # support's edge: d + rho_O^2 / h, its centre of percussion about the pivot (``release``); None: d + h
    tip_over: Array | None = None


def to_local(yaw: Array, x: Array, y: Array) -> tuple[Array, Array]:
    """World components ``(x, y)`` in the frame turned by ``yaw`` (an object's own axes)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return c * x + s * y, -s * x + c * y


def footprint_support(shape: Array, half: Array, yaw: Array, u: Array) -> Array:
    """Support function of the object's base about its centre, ``[D]`` for one object: ``max_p p . u``."""
    ux, uy = to_local(yaw, u[:, 0], u[:, 1])
    box = half[0] * smooth_abs(ux) + half[1] * smooth_abs(uy)
    return jnp.where(shape == BOX, box, half[0] * jnp.ones_like(ux))


def footprint_exit(shape: Array, half: Array, yaw: Array, offset: Array, u: Array) -> Array:
    """``[D]`` distance from a point ``offset`` (relative to the base's centre, inside it) along each ``u``
    to the boundary of the object's base (rectangle ``2 half[0] x 2 half[1]`` turned by ``yaw``, or a
    disc)."""
    ux, uy = to_local(yaw, u[:, 0], u[:, 1])
    px, py = to_local(yaw, offset[0], offset[1])

    def axis(h, p, ui):
        big = jnp.abs(ui) < 1e-6
        return jnp.where(big, FAR, (h - jnp.sign(ui) * p) / jnp.where(big, 1.0, jnp.abs(ui)))

    box = jnp.minimum(axis(half[0], px, ux), axis(half[1], py, uy))
    pu = px * ux + py * uy
    disc = -pu + safe_sqrt(pu * pu - (px * px + py * py) + half[0] ** 2)
    return jnp.maximum(jnp.where(shape == BOX, box, disc), 0.0)


def box_pivot_face(half: Array, yaw: Array, offset: Array, u: Array) -> tuple[Array, Array]:
    """``(n [D, 2], d_n [D])`` for a box base: the outward normal (world frame) of the side the ray from
    ``offset`` (the COM relative to the base's centre) along each ``u`` leaves through, and the distance from
    ``offset`` to that side along it. Tipped toward ``u``, a box turns about that side's edge: its COM moves
    along ``n``, not along ``u``."""
    ux, uy = to_local(yaw, u[:, 0], u[:, 1])
    px, py = to_local(yaw, offset[0], offset[1])
    dx, dy = half[0] - jnp.sign(ux) * px, half[1] - jnp.sign(uy) * py
    tx = jnp.where(jnp.abs(ux) < 1e-6, FAR, dx / jnp.maximum(jnp.abs(ux), 1e-6))
    ty = jnp.where(jnp.abs(uy) < 1e-6, FAR, dy / jnp.maximum(jnp.abs(uy), 1e-6))
    face_x = tx <= ty
    nx, ny = jnp.where(face_x, jnp.sign(ux), 0.0), jnp.where(face_x, 0.0, jnp.sign(uy))
    c, sn = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * nx - sn * ny, sn * nx + c * ny], -1), jnp.where(face_x, dx, dy)


def exit_distance(normal: Array, offset: Array, blocked: Array, p: Array, u: Array) -> tuple[Array, Array]:
    """Ray from ``p`` [2] along each ``u`` [D, 2] to the boundary of ``{x : n . x <= b}`` ([P] half-planes).

    Returns ``(s [D], wall [D])``: the distance and whether the edge crossed is a wall.
    """
    nu = u @ normal.T  # [D, P]
    gap = offset - normal @ p  # [P]
    ok = nu > 1e-6
    t = jnp.where(ok, jnp.maximum(gap, 0.0)[None, :] / jnp.where(ok, nu, 1.0), FAR)
    i = jnp.argmin(t, axis=1)
    s = jnp.min(t, axis=1)
    wall = jnp.take_along_axis(blocked[None, :].repeat(u.shape[0], 0), i[:, None], axis=1)[:, 0]
    return jnp.minimum(s, FAR), wall


def _contains(normal, offset, valid, pts):
    """``[M, Ns]``: which surfaces' polygons contain each point ``pts [M, 2]``."""
    inside = jnp.einsum("mc,spc->msp", pts, normal) <= offset[None] + 1e-6
    return jnp.all(inside, axis=-1) & valid[None]


def landing_height(surfaces: Surfaces, own: Array, below: Array, pts: Array) -> Array:
    """Height of the highest landing surface under each point ``pts [D, 2]`` lower than ``below``.

    ``own`` is the index of the support being left (excluded). The floor (z = 0) always catches.
    """
    hit = _contains(surfaces.normal, surfaces.offset, surfaces.valid & surfaces.landing, pts)
    idx = jnp.arange(surfaces.z.shape[0])
    ok = hit & (surfaces.z[None] < below - 1e-3) & (idx[None] != own)
    return jnp.max(jnp.where(ok, surfaces.z[None], 0.0), axis=1)


def object_mass(obj: Objects, params: Params) -> Array:
    """``[K]`` kg: the scene's masses (``ObjectSpec.base_mass``) times ``Params.mass_scale``."""
    return obj.mass * params.mass_scale


def _one_object(obj: Objects, surfaces: Surfaces, u: Array, mass: Array, friction: Array,
                rolling_resistance: float) -> Geometry:
    k = obj.support
    normal, offset, blocked = surfaces.normal[k], surfaces.offset[k], surfaces.blocked[k]
    com_xy = obj.com[:2]
    s, wall = exit_distance(normal, offset, blocked, com_xy, u)
    # pivot: the base edge the ray from the COM along u crosses (the support's edge where it overhangs);
    # a push along u tips the block about that edge exactly when a_u h >= g d (d = this ray length)
    own = footprint_exit(obj.shape, obj.half, obj.yaw, com_xy - obj.center[:2], u)
    d = jnp.clip(jnp.minimum(own, s), 1e-4, None)
    h = jnp.maximum(obj.com[2] - obj.base_z, 1e-4)
    H = 2.0 * obj.half[2]
    r = obj.half[0]
    box_w = 2.0 * footprint_support(obj.shape, obj.half, obj.yaw, jnp.stack([-u[:, 1], u[:, 0]], -1))
    width = jnp.where(obj.shape == BOX, box_w, 2.0 * r * jnp.ones_like(s))
    inertia_box = mass * ((2 * obj.half[0]) ** 2 + (2 * obj.half[1]) ** 2 + 2 * H * H) / 24.0
    inertia_cyl = mass * (3 * r * r + H * H) / 12.0
    ball = obj.shape == SPHERE
    inertia = jnp.where(obj.shape == BOX, inertia_box, jnp.where(ball, 0.4 * mass * r * r, inertia_cyl))
    rest_h = jnp.min(obj.half)
    land_pts = com_xy[None] + (s + rest_h)[:, None] * u
    drop_z = landing_height(surfaces, k, surfaces.z[k], land_pts)
    resist = jnp.where(ball, rolling_resistance * jnp.ones_like(friction), friction)
    mobility = jnp.where(ball, SOLID_BALL_MOBILITY, 1.0).astype(mass.dtype)
    area = jnp.where(ball, jnp.pi * r * r, width * H)
    # where it lands when it topples: about the pivot, the COM ends ~ (d + h) beyond it, at height ~ d.
    # A cylinder (or a block over the support's edge) turns toward u; a box on its own edge turns about the
    # side the ray leaves through, so its COM travels along that side's normal (a standing book pushed
    # toward a corner falls flat beside itself, not off the nearby edge)
    n_face, d_face = box_pivot_face(obj.half, obj.yaw, com_xy - obj.center[:2], u)
    s_face, wall_face = exit_distance(normal, offset, blocked, com_xy, n_face)
    on_own_edge = (obj.shape == BOX) & (own <= s)
    reach = jnp.where(on_own_edge, d_face + h - s_face, d + h - s)
    # toppling toward u it rotates about the pivot; lying down with the support's edge under it, it goes on
    # over that edge when its angular momentum about the edge still turns it that way: when the edge lies
    # within rho_O^2 / h of the pivot (its centre of percussion; rho_O^2 = k_u^2 + d^2 + h^2, k_u the radius
    # of gyration about the COM's horizontal axis across u), not only within h (its COM beyond the edge)
    ux, uy = to_local(obj.yaw, u[:, 0], u[:, 1])
    k2_box = (H * H + (2.0 * obj.half[0] * ux) ** 2 + (2.0 * obj.half[1] * uy) ** 2) / 12.0
    k2 = jnp.where(obj.shape == BOX, k2_box, jnp.where(ball, 0.4 * r * r, (3.0 * r * r + H * H) / 12.0))
    over = d + (k2 + d * d + h * h) / h
    return Geometry(mass, resist, h, inertia, obj.com[2], rest_h, d, s, wall,
                    jax.lax.stop_gradient(drop_z), width, H, area, obj.shape == CYLINDER, ball, mobility,
                    reach, jnp.where(on_own_edge, wall_face, wall), over)


def object_geometry(scene: Scene, params: Params, n_directions: int,
                    rolling_resistance: float = PhysicsConfig.rolling_resistance) -> Geometry:
    """``Geometry`` of every object (vmapped over the padded object table).

    ``rolling_resistance``: a ball's coefficient ``c_rr`` (rolling resistance force / weight), static.
    """
    obj = scene.objects
    u = directions(n_directions, obj.com.dtype)
    mass = object_mass(obj, params)
    friction = obj.friction * params.friction_scale
    return jax.vmap(_one_object, in_axes=(0, None, None, 0, 0, None))(obj, scene.surfaces, u, mass, friction,
                                                                     rolling_resistance)


# ------------------------------------------------------------------------------------------------ barriers
class Barriers(NamedTuple):
    tip: Array  # [K, D] J to tip the COM over the pivot edge toward u_d (FAR-large for a ball: no edge)
    slide: Array  # [K, D] J to slide the COM past the support's edge (FAR-large through a wall)


class Release(NamedTuple):
    fall: Array  # [K, D] J released when it leaves its support toward u_d
    topple: Array  # [K, D] J released when it tips over but stays on its support
    off_after_tip: Array  # [K, D] in [0, 1]: a toppled object lands with its COM off the support
    roll_off: Array  # [K, D] in [0, 1]: a toppled cylinder can roll off sideways (no wall there)
    # [K, D] as off_after_tip, but a box on its own edge lands along its pivot side's normal
    # (``Geometry.tip_reach``); the earthquake's Load asks for it (``Load.pivot_landing``)
    off_after_tip_pivot: Array | None = None


def barriers(geom: Geometry, gravity: float) -> Barriers:
    mg = (geom.mass * gravity)[:, None]
    h = geom.h[:, None]
    tip = jnp.where(geom.ball[:, None], FAR * mg, mg * (safe_sqrt(geom.d_tip ** 2 + h * h) - h))
    slide = jnp.where(geom.wall, FAR * mg, geom.friction[:, None] * mg * geom.s_exit)
    return Barriers(tip, slide)


def release(geom: Geometry, gravity: float, length_softness: float) -> Release:
    mg = (geom.mass * gravity)[:, None]
    h = geom.h[:, None]
    fall_height = jnp.maximum(geom.z_com[:, None] - geom.drop_z - geom.rest_h[:, None], 0.0)
    # toppled about the pivot, the COM ends ~ (d + h) beyond where it started, at height ~ d: measured along
    # u_d (a push that goes on along u_d carries it that way), or along the pivot side's normal (tip_reach).
    # Along u_d it carries over an edge up to its centre of percussion (``Geometry.tip_over``): MuJoCo's
    # bottles, boxes and books toppled by the reference wind toward an edge fall off it in half the trials
    # within 0.015 m of d + rho_O^2 / h, 0.04-0.06 m beyond d + h (calib/README.md, "Wind 12 m/s";
    # tests/test_wind_physics.py)
    over = geom.d_tip + h if geom.tip_over is None else geom.tip_over
    reach = over - geom.s_exit
    open_ = 1.0 - geom.wall.astype(reach.dtype)
    off = jax.nn.sigmoid(reach / length_softness) * open_
    off_pivot = None
    if geom.tip_reach is not None and geom.tip_wall is not None:
        off_pivot = (jax.nn.sigmoid(geom.tip_reach / length_softness)
                     * (1.0 - geom.tip_wall.astype(reach.dtype)))
    open_ = open_ * (geom.s_exit < 0.5 * FAR)  # the floor has no edge to roll off
    # a cylinder toppled onto its side (h > d) lies with its axis along u_d and rolls freely (no rolling
    # resistance) toward +-90 deg if the disturbance keeps shaking it: it leaves unless walls stand there
    n = geom.wall.shape[1]
    roll_open = 0.5 * (jnp.roll(open_, -(n // 4), axis=1) + jnp.roll(open_, n // 4, axis=1))
    lies = (geom.rolls[:, None] & (h > geom.d_tip)).astype(reach.dtype)
    topple = jnp.where(geom.ball[:, None], 0.0, mg * jnp.maximum(h - geom.d_tip, 0.0))
    return Release(mg * fall_height, topple, off, lies * roll_open, off_pivot)


# -------------------------------------------------------------------------------------------- shared formulas
# Small formulas other models (the Physion push) build on; they take numpy or jax arrays alike.
def tip_rise(d, h):
    """How far the COM rises when a body tips about an edge ``d`` (horizontal lever) from it at COM height
    ``h``: ``sqrt(d^2 + h^2) - h`` (m); times ``m g`` it is the tipping barrier (``barriers``)."""
    return safe_sqrt(d * d + h * h) - h


def blow_impulse(m_limb, speed, inv_mass, restitution):
    """Impulse (N s) of a blow by a body of mass ``m_limb`` at ``speed`` on a body whose inverse effective
    mass at the contact is ``inv_mass`` (``1/m`` free, ``1/m + lever^2 / I`` off-centre, ``lever^2 / I_pivot``
    pivoted): ``(1 + e) speed / (1/m_limb + inv_mass)`` (``impact_work``'s impulse)."""
    return (1.0 + restitution) * speed / (1.0 / m_limb + inv_mass)


def gyration_per_mass(shape, half):
    """Squared radius of gyration (m^2) about a horizontal axis through the COM, the mean of the two axes (as
    ``_one_object``'s inertia): box ``(a^2 + b^2 + 2 H^2) / 24``, cylinder ``(3 r^2 + H^2) / 12``, solid ball
    ``2/5 r^2``. ``shape``: BOX / CYLINDER / SPHERE codes, ``half``: ``[..., 3]`` half extents."""
    hx, hy, hz = half[..., 0], half[..., 1], half[..., 2]
    box = ((2 * hx) ** 2 + (2 * hy) ** 2 + 2 * (2 * hz) ** 2) / 24.0
    cyl = (3 * hx * hx + (2 * hz) ** 2) / 12.0
    ball = 0.4 * hx * hx
    is_box, is_ball = shape == BOX, shape == SPHERE
    return is_box * box + is_ball * ball + (1 - is_box - is_ball) * cyl


def ball_rolling_speed(v0):
    """Speed at which a solid ball launched sliding at ``v0`` (no spin) rolls without slipping once friction
    has spun it up: ``5/7 v0`` (``SOLID_BALL_MOBILITY``; angular momentum about the contact is conserved)."""
    return SOLID_BALL_MOBILITY * v0


def ball_slide_distance(v0, mu, gravity):
    """Distance a solid ball launched sliding at ``v0`` slides (decelerating at ``mu g``) before it rolls:
    ``(v0^2 - (5/7 v0)^2) / 2 mu g = 12 v0^2 / 49 mu g``."""
    return (v0 * v0 - ball_rolling_speed(v0) ** 2) / (2.0 * mu * gravity)


def footprint_extent(shape, half, yaw, u):
    """Exact support function of an object's base about its centre, ``max_p p . u`` for unit ``u [..., 2]``:
    ``half[0] |u_x'| + half[1] |u_y'|`` for a box turned by ``yaw`` (``u'``: ``u`` in its frame), ``half[0]``
    for a disc (``footprint_support`` is the same with a smoothed ``|.|``, for gradients)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    ux = c * u[..., 0] + s * u[..., 1]
    uy = -s * u[..., 0] + c * u[..., 1]
    return jnp.where(shape == BOX, half[0] * jnp.abs(ux) + half[1] * jnp.abs(uy), half[0])

"""The Physion probe ball's push on a tower, as the chance that each interface gives way.

The ball gets an impulse (``v0 = |F| / m_ball``), slides and then rolls to the block whose height range holds
its centre, and strikes it. For every interface ``i`` (the base of object ``i``; ``U_i`` is object ``i`` and
all it carries) ``mechanism_ratios`` gives the work / barrier of each way ``U_i`` can be unseated
(``MECHANISMS``): the block hit knocked out from under what it carries, the interfaces above slipping, ``U_i``
rocking back while dragged, the cap rocking forward, a sphere rolling off, and the blow tipping what carries
the block hit. The formulas are the engine's (``physics``: the blow's impulse, the tipping rise, a ball's
rolling share, gyration radii); the derivations and the variants tried are in ``calib/physion.md``.

An observer's expectation: the ratios are averaged over quadrature nodes of a seen impact speed and a seen
shift of every COM back toward the ball (``Perception``, the experiment's own parameter pytree beside the
engine's ``Params``); mechanisms combine at an interface as a soft maximum at the indicator's temperature, and
``interface_p`` is ``risk.soft_indicator`` of that combined ratio.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import ndtri

from fallrisk_jax.config import Config
from fallrisk_jax.engine.params import PARAMS, Joint, Params, Space, init_params
from fallrisk_jax.engine.physics import (
    SOLID_BALL_MOBILITY,
    ball_rolling_speed,
    ball_slide_distance,
    blow_impulse,
    footprint_exit,
    footprint_extent,
    gyration_per_mass,
    object_mass,
    safe_sqrt,
    tip_rise,
)
from fallrisk_jax.engine.risk import soft_indicator
from fallrisk_jax.physion.stimuli import PhysionStimulus
from fallrisk_jax.scene.device import BOX, CYLINDER, SPHERE, Scene


# ------------------------------------------------------------------------------------------------ parameters
class Perception(NamedTuple):
    """The observer's perceptual noise (unconstrained, log): how an intuitive-physics expectation blurs the
    push.

    log_speed_noise:    log s.d. of the log of the seen impact speed.
    log_position_noise: log s.d. (m) of the seen shift of each COM back toward the ball.
    """

    log_speed_noise: jax.Array
    log_position_noise: jax.Array

    @property
    def speed_noise(self):
        return jnp.exp(self.log_speed_noise)

    @property
    def position_noise(self):
        return jnp.exp(self.log_position_noise)


PERCEPTION = Space(Perception,
                   {"speed_noise": ("log_speed_noise", math.log, math.exp),
                    "position_noise_m": ("log_position_noise", math.log, math.exp)},
                   {"speed_noise": (0.01, 1.5), "position_noise_m": (0.001, 0.2)})
# Weber fractions for seen speed are ~0.1-0.3 in log units; seen positions of a tower's parts a few cm
PERCEPTION_DEFAULTS = {"speed_noise": 0.25, "position_noise_m": 0.02}
SPACE = Joint(PARAMS, PERCEPTION)  # what the Physion fit optimises: (Params, Perception)


def init_theta(cfg: Config, dtype=jnp.float32) -> tuple[Params, Perception]:
    return init_params(cfg, dtype), PERCEPTION.from_physical(PERCEPTION_DEFAULTS, dtype=dtype)


# ------------------------------------------------------------------------------------------------ host inputs
class PushInfo(NamedTuple):
    """Per stimulus, host-computed from the import (geometry only: a uniform mass scale leaves it unchanged).

    Index ``i`` of a ``[K]`` array is interface ``i``, the base of object ``i``; ``U_i`` is object ``i`` and
    all it carries. Horizontal distances are along the push (``+``: the way the ball goes, ``-``: back toward
    it).
    """

    probe_mass: jax.Array  # []
    speed: jax.Array  # [] m/s at impact, before motion_scale
    direction: jax.Array  # [2] unit horizontal
    hit_z: jax.Array  # [] height of the blow
    hit: jax.Array  # [K] one-hot: the block hit (k)
    member: jax.Array  # [K, K] member[i, j]: object j is in U_i (j stands on i, directly or not, or j == i)
    restitution: jax.Array  # [] of the ball on the block hit: PhysX's default combine, the mean bounciness
    above: jax.Array  # [K] 1 where U_i stands on the block hit (i > k)
    mu_dyn: jax.Array  # [K] dynamic friction at interface i (mean of the two objects'; i = 0: with the pad)
    mu_chain: jax.Array  # [K] least static friction of the interfaces k+2..i (large for i <= k+1)
    h: jax.Array  # [K] height of U_i's centre of mass above interface i
    d_back: jax.Array  # [K] U_i's COM to the trailing pivot edge of interface i
    #                        (its own base and the support's)
    d_fwd: jax.Array  # [K] ... to the leading pivot edge
    rho2_back: jax.Array  # [K] U_i's squared radius of gyration about the trailing pivot edge (m^2)
    rho2_fwd: jax.Array  # [K] ... about the leading pivot edge
    s_back: jax.Array  # [K] how far the support under U_i moves forward before U_i's COM is past its
    #                        back edge
    rolls: jax.Array  # [K] 1 for a sphere (it rolls on its support instead of being dragged along)
    cap: jax.Array  # [K] one-hot: the target cap (the top object, a single rigid body)


class PushBatch(NamedTuple):
    """The engine's device scenes and the push inputs beside them (stacked along a leading stimulus axis)."""

    scene: Scene
    push: PushInfo


_SHAPE_CODE = {"box": BOX, "cylinder": CYLINDER, "sphere": SPHERE}  # SceneSpec shape -> device code


def rolling_mu(p) -> float:
    """Sliding friction between the probe and what it rolls on: PhysX's default combine, the average of the
    two dynamic coefficients (0 where the stimulus has no floor pad: no loss)."""
    if not math.isfinite(p.floor_friction):
        return 0.0
    return 0.5 * (p.probe_friction + p.floor_friction)


def approach_distance(st: PhysionStimulus, k: int, u) -> float:
    """How far the ball's centre travels along ``u`` before its surface meets the near face of object
    ``k``."""
    o = st.spec.objects[k]
    u = np.asarray(u, float)
    code = _SHAPE_CODE.get(o.shape, CYLINDER)
    half = float(footprint_extent(code, 0.5 * np.asarray(o.size[:2], float), o.yaw, u))
    face = float(np.dot(np.asarray(o.center[:2]), u)) - half
    return max(face - float(np.dot(np.asarray(st.push.probe_pos[:2]), u)) - st.push.probe_radius, 0.0)


def impact_speed(v0: float, mu: float, dist: float, g: float = 9.81) -> float:
    """Speed of a solid ball pushed through its centre (no spin) after ``dist`` m on a floor of friction
    ``mu``.

    It first slides, decelerating at ``mu g`` while friction spins it up, until it rolls without slipping
    (``physics.ball_rolling_speed``, after ``physics.ball_slide_distance``); it then rolls on at constant
    speed (no rolling resistance in PhysX; the probe's drag is 0 in the Physion controllers)."""
    if mu <= 0.0 or dist <= 0.0:
        return v0
    if dist >= ball_slide_distance(v0, mu, g):
        return ball_rolling_speed(v0)
    return math.sqrt(max(v0 * v0 - 2.0 * mu * g * dist, 0.0))


@jax.jit
def _exits(shape, half, yaw, offset, u):
    """``[Q, D]`` ``physics.footprint_exit`` of Q (footprint, point) queries along the same directions."""
    return jax.vmap(footprint_exit, in_axes=(0, 0, 0, 0, None))(shape, half, yaw, offset, u)


def push_info(st: PhysionStimulus, K: int, gravity: float = 9.81) -> PushInfo:
    spec = st.spec
    objs = spec.objects
    n = len(objs)
    names = [o.name for o in objs]
    member = np.zeros((K, K), np.float32)
    for j, _o in enumerate(objs):  # walk j's support chain down: j is in U_i for every i on it
        cur, seen = j, set()
        while cur is not None and cur not in seen:
            seen.add(cur)
            member[cur, j] = 1.0
            sup = objs[cur].support
            cur = names.index(sup) if sup in names else None
    F = np.asarray(st.push.force[:2], float)
    u = F / max(np.linalg.norm(F), 1e-12)
    hz = float(st.push.probe_pos[2])  # the ball's centre: the blow on a vertical face lands at its height
    lo = np.array([o.center[2] - o.size[2] / 2 for o in objs])
    hi = np.array([o.center[2] + o.size[2] / 2 for o in objs])
    inside = np.flatnonzero((lo <= hz) & (hz <= hi))
    k = int(inside[0]) if inside.size else int(np.argmin(np.minimum(abs(lo - hz), abs(hi - hz))))
    v0 = float(np.linalg.norm(st.push.force)) / st.push.probe_mass  # impulse (N s) / mass
    speed = impact_speed(v0, rolling_mu(st.push), approach_distance(st, k, u), gravity)
    hit = np.zeros(K, np.float32)
    hit[k] = 1.0
    e = 0.5 * (st.push.probe_bounciness + float(st.blocks[k]["bounciness"])) if k < len(st.blocks) else 0.5

    m = np.array([o.mass for o in objs], float)
    com = np.array([o.com for o in objs], float)
    dyn = np.array([float(r["dynamic_friction"]) for r in st.blocks], float)
    sta = np.array([float(r["static_friction"]) for r in st.blocks], float)
    floor = st.push.floor_friction if math.isfinite(st.push.floor_friction) else spec.floor_friction
    code = np.array([_SHAPE_CODE.get(o.shape, CYLINDER) for o in objs], np.int32)
    half = 0.5 * np.array([o.size for o in objs], float)
    yaw = np.array([o.yaw for o in objs], float)
    g2 = gyration_per_mass(code, half)  # [n] about each object's own COM

    def f():
        return np.zeros(K, np.float32)

    above, mu_dyn, mu_chain, h, d_back, d_fwd, rb, rf, s_back, rolls = (f() for _ in range(10))
    big = 10.0
    mu_chain[:] = big
    # padding: finite, harmless (and NaN-free grads)
    h[:], d_back[:], d_fwd[:], s_back[:] = 1.0, 1.0, 1.0, big
    sups, coms, groups = [], [], []
    for i in range(n):
        js = np.flatnonzero(member[i, :n] > 0)
        C = (m[js, None] * com[js]).sum(0) / m[js].sum()
        h[i] = max(C[2] - lo[i], 1e-4)
        sup = names.index(objs[i].support) if objs[i].support in names else None
        mu_dyn[i] = 0.5 * (dyn[i] + (dyn[sup] if sup is not None else floor))
        above[i] = float(i > k)
        if i >= k + 2:
            mu_chain[i] = (min(mu_chain[i - 1], 0.5 * (sta[i] + sta[sup])) if sup is not None
                           else mu_chain[i - 1])
        elif i > 0:
            mu_chain[i] = mu_chain[i - 1]
        rolls[i] = float(st.blocks[i].get("shape") == "sphere")
        sups.append(sup)
        coms.append(C)
        groups.append(js)
    # pivot edges: where the contact patch ends, the nearer of the object's own base edge and the support's
    # edge, back (-u) and forward (+u) from U_i's COM; one engine call for all (object, point) queries
    q_obj = list(range(n)) + [s if s is not None else i for i, s in enumerate(sups)]
    q_pt = np.array(coms + coms)[:, :2]
    centres = np.array([objs[j].center[:2] for j in q_obj])
    ex = np.asarray(_exits(code[q_obj], half[q_obj, :2], yaw[q_obj], q_pt - centres, np.array([-u, u])))
    for i, (sup, C, js) in enumerate(zip(sups, coms, groups, strict=True)):
        db, dfw = ex[i]
        if sup is not None:
            s_back[i], db, dfw = ex[n + i, 0], min(db, ex[n + i, 0]), min(dfw, ex[n + i, 1])
        d_back[i], d_fwd[i] = db, dfw
        for piv, out in ((-db, rb), (dfw, rf)):  # parallel axes: about the pivot edge
            xu = (com[js, :2] - C[:2]) @ u - piv
            zz = com[js, 2] - lo[i]
            out[i] = float((m[js] * (g2[js] + xu ** 2 + zz ** 2)).sum() / m[js].sum())
    cap = np.zeros(K, np.float32)
    cap[n - 1] = 1.0
    a = jnp.asarray
    return PushInfo(a(st.push.probe_mass, jnp.float32), a(speed, jnp.float32), a(u, jnp.float32),
                    a(hz, jnp.float32), a(hit), a(member), a(e, jnp.float32), a(above), a(mu_dyn),
                    a(mu_chain), a(h), a(d_back), a(d_fwd), a(np.maximum(rb, 1e-6)), a(np.maximum(rf, 1e-6)),
                    a(s_back), a(rolls), a(cap))


# -------------------------------------------------------------------------------------------- device model
def _quantile_nodes(n: int) -> np.ndarray:
    """Standard normal quantiles at the midpoints of ``n`` equal-probability bins (fixed quadrature nodes)."""
    return ndtri((np.arange(n) + 0.5) / n)


N_SPEED, N_POS = 6, 4
_ZV, _ZP = np.meshgrid(_quantile_nodes(N_SPEED), _quantile_nodes(N_POS), indexing="ij")
Z_SPEED, Z_POS = _ZV.ravel(), _ZP.ravel()  # [S] joint nodes, equal weights
TINY = 1e-30


def _log(x):
    return jnp.log(jnp.maximum(x, TINY))


def _rock_work(acc, d, h, rho2, T, g):
    """Housner rocking of a block of height ``h`` (COM), pivot lever ``d``, its base accelerated at ``acc``
    for ``T`` s: excess velocity ``(acc - g d / h)^+ T``; returns (rocking work ``(h dv)^2 / 2 rho2``, barrier
    ``g tip_rise(d, h)``), both per unit mass (``rho2 = I_pivot / M``)."""
    dv = jnp.maximum(acc - g * d / h, 0.0) * T
    return (h * dv) ** 2 / (2.0 * rho2), jnp.maximum(g * tip_rise(d, h), 1e-9)


def rebound_fraction(d_b, d_f, rho2_b, rho2_f):
    """Share of a rocking body's kinetic energy that carries on past upright when it swings back from its
    trailing edge onto its leading one: angular momentum about the new pivot is conserved, so
    ``w'/w = 1 - d_f (d_f + d_b) / rho_f^2`` and ``E'/E = (rho_f^2 / rho_b^2) (w'/w)^2`` (Housner's
    ``(1 - 3/2 sin^2 alpha)^2`` for a centred rectangular block)."""
    wr = 1.0 - d_f * (d_f + d_b) / rho2_f
    return rho2_f / rho2_b * wr * wr


def mechanism_ratios(pu: PushInfo, mass: jax.Array, valid: jax.Array, base_z: jax.Array, params: Params,
                     noise: Perception, g: float) -> jax.Array:
    """``[M, K, S]`` work / barrier of every mechanism at every interface for every perception sample."""
    z_v = jnp.asarray(Z_SPEED, mass.dtype)
    z_p = jnp.asarray(Z_POS, mass.dtype)
    m = mass * valid
    fs = params.friction_scale
    v = pu.speed * params.motion_scale * jnp.exp(noise.speed_noise * z_v)  # [S] seen impact speed
    eps = noise.position_noise * z_p  # [S] seen shift of each COM back toward the ball (m)
    e = pu.restitution
    mb = pu.probe_mass
    k_next = jnp.roll(pu.hit, 1)  # interface k+1
    m_k = jnp.maximum(jnp.sum(pu.hit * m), 1e-9)
    M_up = jnp.maximum(jnp.sum(pu.above * m), 1e-9)
    mu1 = fs * jnp.sum(k_next * pu.mu_dyn)
    mu_fl = fs * jnp.sum(pu.hit * pu.mu_dyn)
    # the blow: the block hit takes the impulse alone (what stands on it is held by friction only, which
    # transmits no impulse in a collision this short)
    V = blow_impulse(mb, v, 1.0 / m_k, e) / m_k  # [S]
    # phase 1: the block hit slides out under the part above (slowed by both frictions), which is dragged
    # forward at mu1 g until they move together
    a_blk = g * (mu1 * M_up + mu_fl * (m_k + M_up)) / m_k
    a_up = mu1 * g
    t1 = V / (a_blk + a_up)
    x1 = 0.5 * V * t1  # relative slip
    Vc = a_up * t1
    # phase 2: together they slide to rest on the floor friction
    a2 = jnp.maximum(mu_fl * g, 1e-6)
    X = 0.5 * a_up * t1 ** 2 + Vc ** 2 / (2.0 * a2)  # how far the part above travels

    def col(x):  # [K] -> [K, 1]
        return x[:, None]

    s_back = jnp.maximum(col(pu.s_back) - eps[None, :], 1e-3)
    d_back = jnp.maximum(col(pu.d_back) - eps[None, :], 1e-3)
    d_fwd = jnp.maximum(col(pu.d_fwd) + eps[None, :], 1e-3)
    h = col(pu.h)
    knock = col(k_next) * x1[None, :] / s_back  # the support is pulled out from under U_{k+1}
    acc_i = jnp.minimum(a_up, fs * col(pu.mu_chain) * g)
    above = col(pu.above)
    higher = above * (1.0 - col(k_next))  # interfaces k+2.. slip when the drag beats their friction
    slip = higher * 0.5 * jnp.maximum(a_up - fs * col(pu.mu_dyn) * g, 0.0) * t1[None, :] ** 2 / s_back
    w_back, bar_b = _rock_work(acc_i, d_back, h, col(pu.rho2_back), t1[None, :], g)
    rock_b = above * w_back / bar_b  # dragged: tips back
    # a sphere on a support that travels X rolls back relative to it by its mobility (5/7) of X (rolling on an
    # accelerated support: a = 2/7 a_support)
    roll = col(pu.rolls) * above * SOLID_BALL_MOBILITY * X[None, :] / s_back
    # U_i carrying the block hit (i <= k) takes the blow at ``arm`` above its base and tips over its leading
    # edge; pivot-constrained inverse effective mass arm^2 / I_pivot
    arm = jnp.maximum(pu.hit_z - col(base_z), 1e-4)
    M_i = col(jnp.maximum(pu.member @ m, 1e-9))
    i_piv = M_i * col(pu.rho2_fwd)
    j_p = blow_impulse(mb, v[None, :], arm ** 2 / i_piv, e)
    w_blow = (j_p * arm) ** 2 / (2.0 * i_piv)
    blow = (1.0 - above) * w_blow / jnp.maximum(M_i * g * tip_rise(d_fwd, h), 1e-9)
    # the cap rocks forward: rocked back by the drag (not over), it swings back through upright and carries
    # the rebound share of that work onto its leading edge, while its support is braked by the floor
    # (mu_k g for V_c / mu_k g s: Housner's excess velocity); the two forward angular velocities add
    e_back = rebound_fraction(d_back, d_fwd, col(pu.rho2_back), col(pu.rho2_fwd)) * jnp.minimum(w_back, bar_b)
    w_brake, bar_f = _rock_work(a2, d_fwd, h, col(pu.rho2_fwd), (Vc / a2)[None, :], g)
    cap_fwd = col(pu.cap) * above * (safe_sqrt(e_back) + safe_sqrt(w_brake)) ** 2 / bar_f
    return jnp.stack([knock, slip, rock_b, roll, blow, cap_fwd])


MECHANISMS = ("knock_out", "slip", "rock_back", "roll_off", "blow_tip", "cap_rock_forward")


def interface_p(theta: tuple[Params, Perception], batch: PushBatch, cfg: Config) -> jax.Array:
    """``[K]`` chance that interface ``i`` gives way (``U_i`` is unseated) for one stimulus; 0 at padding."""
    params, noise = theta
    obj = batch.scene.objects
    r = mechanism_ratios(batch.push, object_mass(obj, params), obj.valid, obj.base_z, params, noise,
                         cfg.physics.gravity)  # [M, K, S]
    # any mechanism unseats U_i: a soft maximum at the indicator's own temperature, so that
    # sigma(log R / tau) = sum_m odds_m / (1 + sum_m odds_m) (odds_m = r_m^(1/tau)), -> 1[max_m r_m >= 1]
    tau = params.tau
    log_r = tau * jax.scipy.special.logsumexp(_log(r) / tau, axis=0)  # [K, S]
    p = jnp.mean(soft_indicator(jnp.exp(log_r), 1.0, tau), axis=-1)
    return jnp.where(obj.valid, p, 0.0)


@dataclass(frozen=True)
class PushModel:
    """``(theta, stacked PushBatch) -> [B, K]`` interface p: a model for ``calibrate.fit_model``
    (hashable)."""

    cfg: Config

    def __call__(self, theta, batch: PushBatch) -> jax.Array:
        return jax.vmap(lambda b: interface_p(theta, b, self.cfg))(batch)

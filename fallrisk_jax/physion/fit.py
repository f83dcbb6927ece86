"""Physion towers: the probe ball's push as a disturbance field, fitted to human judgments (``fallrisk physion``).

Field ``"push"`` (registered in ``fields.FIELDS``).  The push is an impulse: TDW's force commands act at once
(only ``add_constant_force`` accelerates gradually) and the Physion controller samples ``F = probe mass x
force_scale``, so ``v0 = |F| / m_b`` is 0.6-15 m/s in the data; a force for one 0.01 s step would give
0.006-0.15 m/s, too slow to reach the tower (~0.5 m away) in the 1.5 s clip, let alone topple the 40 % that fall.
The ball starts ~1 m out on the zone pad and slides (friction: the mean of the two dynamic coefficients, PhysX's
default combine), spinning up, until it rolls at ``5/7 v0``; its speed where it meets the near face of the block
hit is ``impact_speed`` (times ``Params.motion_scale``).  It hits block ``k``, the block whose height range holds
the ball's centre, at that height; the restitution is the mean of the ball's and block's bounciness.

The ball always meets the bottom block (``k = 0`` in all 150 stimuli: its centre height, 0.15-0.2 m, lies in
the bottom block and its path crosses the block's footprint).  For every interface ``i`` (the base of object
``i``), ``U_i`` is object ``i`` and all it carries (mass ``M_i``, COM ``C_i`` at ``h_i`` above the interface);
``mechanism_ratios`` gives work / barrier of each way ``U_i`` can be unseated (``MECHANISMS``):

* **the blow**: the block hit takes the impulse alone, ``V = (1 + e) v / (1/m_b + 1/m_k) / m_k`` (what stands
  on it is held by friction only, and friction transmits no impulse in a collision this short);
* **knock-out** (interface ``k+1``): the block slides out under ``U_{k+1}``, slowed by both frictions
  (``a_blk = g (mu_{k+1} M + mu_k (m_k + M)) / m_k``) while ``U_{k+1}`` is dragged forward at ``mu_{k+1} g``;
  their relative slip ``x_1 = V^2 / 2 (a_blk + a_up)`` against the distance ``s`` from ``C_{k+1}`` back to the
  block's trailing edge (past it, ``U_{k+1}`` loses its support and topples off): ratio ``x_1 / s``;
* **slip** (interfaces above): the drag ``mu_{k+1} g`` beats an interface's own friction for the slip time;
* **rocking back** while dragged (base acceleration ``min(mu_{k+1}, static mu up the chain) g`` for the slip
  time ``t_1``): Housner's rocking block, excess velocity ``(a - g d / h)^+ t``, work ``(M h dv)^2 / 2 I_pivot``
  against ``M g (sqrt(d^2 + h^2) - h)``, pivot at the trailing edge of the contact patch.  Forward rocking while
  the stack is braked by the floor (``mu_k g`` for ``V_c / mu_k g``) is left out for every ``U_i`` but the
  cap's (next item): its excess velocity is bounded
  by the small common speed ``V_c`` after the slip, and with it in, the held-out fit to the human judgments was
  worse (Pearson 0.816 vs 0.839 at fold seed 0, 0.810 vs 0.834 and 0.809 vs 0.819 at seeds 1 and 2; the fit
  then pins ``friction_scale`` near its lower bound, which silences the drag and the rocking altogether);
* **the cap rocks forward** (the target cap only, interface ``n-1``): rocked back by the drag but not over, it
  swings back through upright onto its leading edge carrying the rebound share of that work
  (``rebound_fraction``: angular momentum about the new pivot, ``w'/w = 1 - d_f (d_f + d_b) / rho_f^2``,
  Housner's ``(1 - 3/2 sin^2 alpha)^2`` for a centred block, so a slender cap keeps most of it and a squat one
  almost none), while its support is braked by the floor (``mu_k g`` for ``V_c / mu_k g``: Housner's excess
  velocity); the two forward angular velocities add: ratio ``(sqrt(E_rebound) + sqrt(W_brake))^2`` over the
  forward barrier.  A MuJoCo run of the ball hitting a 3-object Physion tower (``nb2_..._tdwroom_0008``, human
  0.97) shows it: the stack slides ~0.3 m (no knock-out), block 1 rocks back 8 deg and settles, the slender cap
  rocks back 16 deg, swings forward and falls off the front.  Held-out Pearson 0.839 -> 0.851 (fold seed 0),
  0.834 -> 0.848 and 0.819 -> 0.843 (seeds 1, 2); accuracy 0.787 -> 0.827, 0.787 -> 0.813, 0.767 -> 0.787.
  For every ``U_i`` above the block hit instead of the cap alone it was worse (in-sample r 0.830 vs 0.861:
  the fit then pins ``friction_scale`` at 0.11); the braking alone (no rebound) gives in-sample 0.859,
  energies added instead of velocities 0.860; the braking capped at the static friction up the chain (as the
  drag is) held-out 0.849, 0.847, 0.842 at seeds 0, 1, 2;
* **roll-off**: a sphere on a support that travels ``X`` (slip phase plus braking) rolls back ``5/7 X``
  relative to it (rolling on an accelerated support: ``a = 2/7 a_support``), against its distance to the edge;
* **blow tip** (``U_i`` carrying the block hit): the blow at ``a`` above the base against the pivot-constrained
  effective mass ``I_pivot / a^2``, tipping over the leading edge.

Frictions are PhysX's default combine (the mean of the two objects' coefficients: dynamic for slipping and
braking, static for holding), times ``Params.friction_scale``; masses times ``Params.mass_scale`` (the ball's
mass is not scaled: an observer sees block sizes, not the ball's density).  Mechanisms combine at one interface
as a soft maximum at the indicator's temperature (``sigma(log R / tau) = sum odds / (1 + sum odds)``).

**Perception** (an intuitive-physics expectation): the ratios are evaluated on ``S = 6 x 4`` quadrature nodes
of a seen impact speed ``v exp(speed_noise z_v)`` and a seen shift ``position_noise z_p`` of every COM back
toward the ball (shortening ``s`` and the trailing lever, lengthening the leading one); ``p_fall_i`` is the mean
over the nodes of ``sigma(log R / tau)``.  The Load carries ``R`` against the object's own sliding barrier in
its best-conditioned direction bin (the mechanisms already hold the push's direction), so ``risk.evaluate``
returns ``p_fall_i = P(U_i is unseated)``; the cap reaches the floor pad (5 m x 5 m: anywhere it can land)
when any interface fails: ``p_cap = 1 - prod_i (1 - p_fall_i)`` (``calibrate.stimulus_p``).

**Tried and left out** (in-sample Pearson with all default leaves fitted, against 0.849 without the cap's
forward rocking; the rest as above): after a knock-out, ``U_{k+1}`` landing with its dragged speed ``V_c``
braked by the floor's friction impulse, every ``U_j`` in it tipping forward on that velocity step, as a
condition for the cap to come down (0.800; held-out 0.783 at seed 0) or as one more mechanism (0.833); the
cap separating from a support that drops away only when the tilt it is left at (``atan(height / base)``)
passes its own tipping or sliding angle (0.845; tipping only 0.814); the tablecloth pull (the block clearing
``U_{k+1}``'s whole base, which then drops with the tilt gained while hanging over the trailing edge and
survives below its tipping angle: 0.806; plus tripping over the leading edge on landing: 0.815; the fastest
pushes, where the block clears the base, are the ones where humans and the truth say the cap falls); the
zone's floor friction times 3 or 5 (0.847, 0.843); the stimulus combined as the most likely interface
(0.820) or over one shared perceptual sample (0.845).

The push data ride beside the device scene in ``PushScene`` (``Scene``'s three fields plus ``push``): the core
``Scene`` has no slot for per-scene field inputs (see the report to the lead).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import ndtri

from fallrisk_jax.fit import calibrate
from fallrisk_jax.fit import metrics
from fallrisk_jax.config import Config, load_config
from fallrisk_jax.errors import InputError
from fallrisk_jax.engine.fields import Load, register_field
from fallrisk_jax.engine.params import init_params, to_physical
from fallrisk_jax.engine.physics import Geometry, barriers, safe_sqrt
from fallrisk_jax.physion.stimuli import PhysionStimulus, load_physion
from fallrisk_jax.fit.rankings import Judgment
from fallrisk_jax.scene.device import Grid, Objects, Surfaces, build_scene, common_shapes, needed_shapes


class PushInfo(NamedTuple):
    """Per stimulus, host-computed from the import (geometry only: a uniform mass scale leaves it unchanged).

    Index ``i`` of a ``[K]`` array is interface ``i``, the base of object ``i``; ``U_i`` is object ``i`` and all
    it carries. Horizontal distances are along the push (``+``: the way the ball goes, ``-``: back toward it).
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
    d_back: jax.Array  # [K] U_i's COM to the trailing pivot edge of interface i (its own base and the support's)
    d_fwd: jax.Array  # [K] ... to the leading pivot edge
    rho2_back: jax.Array  # [K] U_i's squared radius of gyration about the trailing pivot edge (m^2)
    rho2_fwd: jax.Array  # [K] ... about the leading pivot edge
    s_back: jax.Array  # [K] how far the support under U_i moves forward before U_i's COM is past its back edge
    rolls: jax.Array  # [K] 1 for a sphere (it rolls on its support instead of being dragged along)
    cap: jax.Array  # [K] one-hot: the target cap (the top object, a single rigid body)


class PushScene(NamedTuple):
    objects: Objects
    surfaces: Surfaces
    grid: Grid
    push: PushInfo


def rolling_mu(p) -> float:
    """Sliding friction between the probe and what it rolls on: PhysX's default combine, the average of the two
    dynamic coefficients (0 where the stimulus has no floor pad: no loss)."""
    if not math.isfinite(p.floor_friction):
        return 0.0
    return 0.5 * (p.probe_friction + p.floor_friction)


def footprint_exit_np(o, p, u) -> float:
    """Distance from the point ``p`` (world xy) along unit ``u`` to the edge of object ``o``'s footprint (box
    or disc); 0 when ``p`` lies outside it on that side. The host twin of ``physics.footprint_exit`` (same
    formula; calling the jnp one eagerly here makes ``push_info`` 10x slower); a test keeps them equal."""
    off = np.asarray(p, float)[:2] - np.asarray(o.center[:2], float)
    u = np.asarray(u, float)
    if o.shape == "box":
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        uo = np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1]])
        po = np.array([c * off[0] + s * off[1], -s * off[0] + c * off[1]])
        t = [(0.5 * o.size[a] - math.copysign(1.0, uo[a]) * po[a]) / abs(uo[a]) if abs(uo[a]) > 1e-9 else math.inf
             for a in (0, 1)]
        return max(min(t), 0.0)
    r = 0.5 * o.size[0]
    pu = float(off @ u)
    return max(-pu + math.sqrt(max(pu * pu - float(off @ off) + r * r, 0.0)), 0.0)


def approach_distance(st: PhysionStimulus, k: int, u) -> float:
    """How far the ball's centre travels along ``u`` before its surface meets the near face of object ``k``."""
    o = st.spec.objects[k]
    u = np.asarray(u, float)
    if o.shape == "box":
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        half = 0.5 * (abs(c * u[0] + s * u[1]) * o.size[0] + abs(-s * u[0] + c * u[1]) * o.size[1])
    else:
        half = 0.5 * o.size[0]
    face = float(np.dot(np.asarray(o.center[:2]), u)) - half
    return max(face - float(np.dot(np.asarray(st.push.probe_pos[:2]), u)) - st.push.probe_radius, 0.0)


def impact_speed(v0: float, mu: float, dist: float, g: float = 9.81) -> float:
    """Speed of a solid ball pushed through its centre (no spin) after ``dist`` m on a floor of friction ``mu``.

    It first slides, decelerating at ``mu g`` while friction spins it up, until it rolls without slipping at
    ``5/7 v0`` (after ``12 v0^2 / 49 mu g`` m); it then rolls on at constant speed (no rolling resistance in
    PhysX; the probe's drag is 0 in the Physion controllers)."""
    if mu <= 0.0 or dist <= 0.0:
        return v0
    if dist >= 12.0 * v0 * v0 / (49.0 * mu * g):
        return 5.0 * v0 / 7.0
    return math.sqrt(max(v0 * v0 - 2.0 * mu * g * dist, 0.0))


def _gyration_per_mass(o) -> float:
    """Squared radius of gyration about a horizontal axis through the COM (the mean of the two axes, as
    ``physics._one_object``)."""
    H = o.size[2]
    if o.shape == "box":
        return (o.size[0] ** 2 + o.size[1] ** 2 + 2 * H * H) / 24.0
    r = 0.5 * o.size[0]
    return (3 * r * r + H * H) / 12.0


def push_info(st: PhysionStimulus, K: int, gravity: float = 9.81) -> PushInfo:
    spec = st.spec
    objs = spec.objects
    n = len(objs)
    names = [o.name for o in objs]
    member = np.zeros((K, K), np.float32)
    for j, o in enumerate(objs):  # walk j's support chain down: j is in U_i for every i on it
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
    def f():
        return np.zeros(K, np.float32)

    above, mu_dyn, mu_chain, h, d_back, d_fwd, rb, rf, s_back, rolls = (f() for _ in range(10))
    big = 10.0
    mu_chain[:] = big
    h[:], d_back[:], d_fwd[:], s_back[:] = 1.0, 1.0, 1.0, big  # padding: finite, harmless (and NaN-free grads)
    for i in range(n):
        js = np.flatnonzero(member[i, :n] > 0)
        M = m[js].sum()
        C = (m[js, None] * com[js]).sum(0) / M
        h[i] = max(C[2] - lo[i], 1e-4)
        sup = names.index(objs[i].support) if objs[i].support in names else None
        mu_dyn[i] = 0.5 * (dyn[i] + (dyn[sup] if sup is not None else floor))
        above[i] = float(i > k)
        if i >= k + 2:
            mu_chain[i] = min(mu_chain[i - 1], 0.5 * (sta[i] + sta[sup])) if sup is not None else mu_chain[i - 1]
        elif i > 0:
            mu_chain[i] = mu_chain[i - 1]
        # pivot edges: where the contact patch ends, i.e. the nearer of the object's own base edge and the
        # support's edge
        db = footprint_exit_np(objs[i], C, -u)
        dfw = footprint_exit_np(objs[i], C, u)
        if sup is not None:
            sb = footprint_exit_np(objs[sup], C, -u)
            s_back[i], db = sb, min(db, sb)
            dfw = min(dfw, footprint_exit_np(objs[sup], C, u))
        d_back[i], d_fwd[i] = db, dfw
        for piv, out in ((-db, rb), (dfw, rf)):
            xu = (com[js, :2] - C[:2]) @ u - piv
            zz = com[js, 2] - lo[i]
            g2 = np.array([_gyration_per_mass(objs[j]) for j in js])
            out[i] = float((m[js] * (g2 + xu ** 2 + zz ** 2)).sum() / M)
        rolls[i] = float(st.blocks[i].get("shape") == "sphere")
    del gravity
    cap = np.zeros(K, np.float32)
    cap[n - 1] = 1.0
    a = jnp.asarray
    return PushInfo(a(st.push.probe_mass, jnp.float32), a(speed, jnp.float32), a(u, jnp.float32),
                    a(hz, jnp.float32), a(hit), a(member), a(e, jnp.float32), a(above), a(mu_dyn), a(mu_chain),
                    a(h), a(d_back), a(d_fwd), a(np.maximum(rb, 1e-6)), a(np.maximum(rf, 1e-6)), a(s_back),
                    a(rolls), a(cap))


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
    """Housner rocking of a block of height ``h`` (COM), pivot lever ``d``, its base accelerated at ``acc`` for
    ``T`` s: excess velocity ``(acc - g d / h)^+ T``; returns (rocking work ``(h dv)^2 / 2 rho2``, barrier
    ``g (sqrt(d^2 + h^2) - h)``), both per unit mass (``rho2 = I_pivot / M``)."""
    dv = jnp.maximum(acc - g * d / h, 0.0) * T
    return (h * dv) ** 2 / (2.0 * rho2), jnp.maximum(g * (safe_sqrt(d * d + h * h) - h), 1e-9)


def _rock_ratio(acc, d, h, rho2, T, g):
    """``_rock_work``'s work over its barrier (the mass cancels)."""
    work, barrier = _rock_work(acc, d, h, rho2, T, g)
    return work / barrier


def rebound_fraction(d_b, d_f, rho2_b, rho2_f):
    """Share of a rocking body's kinetic energy that carries on past upright when it swings back from its
    trailing edge onto its leading one: angular momentum about the new pivot is conserved, so
    ``w'/w = 1 - d_f (d_f + d_b) / rho_f^2`` and ``E'/E = (rho_f^2 / rho_b^2) (w'/w)^2`` (Housner's
    ``(1 - 3/2 sin^2 alpha)^2`` for a centred rectangular block)."""
    wr = 1.0 - d_f * (d_f + d_b) / rho2_f
    return rho2_f / rho2_b * wr * wr


def mechanism_ratios(pu: PushInfo, mass: jax.Array, valid: jax.Array, base_z: jax.Array, params, g: float
                     ) -> jax.Array:
    """``[M, K, S]`` work / barrier of every mechanism at every interface for every perception sample."""
    z_v = jnp.asarray(Z_SPEED, mass.dtype)
    z_p = jnp.asarray(Z_POS, mass.dtype)
    m = mass * valid
    fs = params.friction_scale
    v = pu.speed * params.motion_scale * jnp.exp(params.speed_noise * z_v)  # [S] seen impact speed
    eps = params.position_noise * z_p  # [S] seen shift of each COM back toward the ball (m)
    e = pu.restitution
    mb = pu.probe_mass
    k_next = jnp.roll(pu.hit, 1)  # interface k+1
    m_k = jnp.maximum(jnp.sum(pu.hit * m), 1e-9)
    M_up = jnp.maximum(jnp.sum(pu.above * m), 1e-9)
    mu1 = fs * jnp.sum(k_next * pu.mu_dyn)
    mu_fl = fs * jnp.sum(pu.hit * pu.mu_dyn)
    # the blow: the block hit takes the impulse alone (what stands on it is held by friction only, which
    # transmits no impulse in a collision this short)
    V = (1.0 + e) * v / (1.0 / mb + 1.0 / m_k) / m_k  # [S]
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
    rock_b = above * _rock_ratio(acc_i, d_back, h, col(pu.rho2_back), t1[None, :], g)  # dragged: tips back
    # a sphere on a support that travels X rolls back 5/7 X relative to it (rolling on an accelerated
    # support: a = 2/7 a_support)
    roll = col(pu.rolls) * above * (5.0 / 7.0) * X[None, :] / s_back
    # U_i carrying the block hit (i <= k) takes the blow at ``arm`` above its base and tips over its leading
    # edge; pivot-constrained effective mass I_pivot / arm^2
    arm = jnp.maximum(pu.hit_z - col(base_z), 1e-4)
    M_i = col(jnp.maximum(pu.member @ m, 1e-9))
    i_piv = M_i * col(pu.rho2_fwd)
    j_p = (1.0 + e) * v[None, :] / (1.0 / mb + arm ** 2 / i_piv)
    w_blow = (j_p * arm) ** 2 / (2.0 * i_piv)
    b_blow = M_i * g * (safe_sqrt(d_fwd ** 2 + h ** 2) - h)
    blow = (1.0 - above) * w_blow / jnp.maximum(b_blow, 1e-9)
    # the cap rocks forward: rocked back by the drag (not over), it swings back through upright and carries
    # the rebound share of that work onto its leading edge, while its support is braked by the floor
    # (mu_k g for V_c / mu_k g s: Housner's excess velocity); the two forward angular velocities add
    w_back, bar_b = _rock_work(acc_i, d_back, h, col(pu.rho2_back), t1[None, :], g)
    e_back = rebound_fraction(d_back, d_fwd, col(pu.rho2_back), col(pu.rho2_fwd)) * jnp.minimum(w_back, bar_b)
    w_brake, bar_f = _rock_work(a2, d_fwd, h, col(pu.rho2_fwd), (Vc / a2)[None, :], g)
    cap_fwd = col(pu.cap) * above * (safe_sqrt(e_back) + safe_sqrt(w_brake)) ** 2 / bar_f
    return jnp.stack([knock, slip, rock_b, roll, blow, cap_fwd])


MECHANISMS = ("knock_out", "slip", "rock_back", "roll_off", "blow_tip", "cap_rock_forward")


def push(scene: PushScene, geom: Geometry, params, cfg: Config) -> Load:
    obj, pu = scene.objects, scene.push
    g = cfg.physics.gravity
    D = cfg.physics.n_directions
    r = mechanism_ratios(pu, geom.mass, obj.valid, obj.base_z, params, g)  # [M, K, S]
    # any mechanism unseats U_i: a soft maximum at the indicator's own temperature, so that
    # sigma(log R / tau) = sum_m odds_m / (1 + sum_m odds_m) (odds_m = r_m^(1/tau)), -> 1[max_m r_m >= 1]
    tau = params.tau
    log_r = tau * jax.scipy.special.logsumexp(_log(r) / tau, axis=0)  # [K, S]
    # ``risk.evaluate`` compares a Load with the object's own barriers; the mechanisms above already hold the
    # push's direction, so the composite ratio R is carried in the direction bin where the object's own sliding
    # barrier is largest (never zero, never a wall: a COM overhanging its support's edge has a zero barrier
    # toward it), as R x that barrier
    own = barriers(geom, g).slide * (1.0 - geom.wall.astype(log_r.dtype))  # [K, D]
    wd = jax.nn.one_hot(jnp.argmax(own, axis=1), D, dtype=log_r.dtype)  # [K, D]
    own_slide = jnp.maximum(jnp.sum(own * wd, axis=1), 1e-12)  # [K]
    S = log_r.shape[1]
    w_slide = own_slide[:, None, None] * (wd[:, :, None] * jnp.exp(log_r)[:, None, :] + (1.0 - wd)[:, :, None])
    weight = jnp.broadcast_to(wd[:, :, None] / S, w_slide.shape)
    return Load(weight, w_slide, jnp.zeros_like(w_slide))


register_field("push", push)

PHYSION_OVERRIDES = {"grid.voxel_size_m": 0.5, "grid.round_cells": 1}  # the push field needs no occupancy


def physion_config(path=None) -> Config:
    return load_config(path, PHYSION_OVERRIDES)


def build_batch(stims: list[PhysionStimulus], cfg: Config) -> PushScene:
    sh = common_shapes([needed_shapes(s.spec, cfg) for s in stims])
    out = []
    for st in stims:
        sc = build_scene(st.spec, cfg, sh)
        out.append(PushScene(sc.objects, sc.surfaces, sc.grid, push_info(st, sh.K, cfg.physics.gravity)))
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *out)


def physion_judgments(stims) -> list[Judgment]:
    return [Judgment(s.name, None, s.human_p_yes, s.c) for s in stims]


DEFAULT_FIT = ("motion_scale", "friction_scale", "mass_scale", "tau", "speed_noise", "position_noise_m")


def run_cv(stims, cfg: Config, folds: int = 5, fit_names=DEFAULT_FIT,
           steps: int = 40, seed: int = 0, progress: bool = False, method: str = "lbfgs") -> dict:
    """Fit on k-1 folds, predict the held-out fold; returns predictions, folds and per-fold params."""
    fields = ("push",)
    names = [s.name for s in stims]
    scenes = build_batch(stims, cfg)
    data = calibrate.encode([], physion_judgments(stims), names, {n: [o.name for o in s.spec.objects]
                                                                  for n, s in zip(names, stims)})
    fold = calibrate.fold_of(names, folds, seed)
    p0 = init_params(cfg)
    pred = np.zeros(len(stims))
    per_fold = []
    npair = data.pair_w.shape[0]
    for k in range(folds):
        train = fold != k
        pk, losses = calibrate.fit(p0, scenes, calibrate.with_weights(data, np.zeros(npair), train), cfg, fields,
                                   list(fit_names), steps, lr=0.1, progress=progress,
                                   desc=f"physion fold {k + 1}/{folds}", method=method)
        pr = calibrate.predictions(pk, scenes, data, cfg, fields)["p_judgment"]
        pred[~train] = pr[~train]
        per_fold.append({n: to_physical(pk)[n] for n in fit_names} | {"final_loss": losses[-1]})
    return {"p_model": pred, "fold": fold, "per_fold": per_fold}


def summarize(stims, p_model) -> dict:
    hp = np.array([s.human_p_yes for s in stims])
    lab = np.array([s.target_hit_zone_label for s in stims])
    corr = np.array([s.correct for s in stims])
    n = np.array([s.c for s in stims])
    sh = metrics.binomial_split_half(hp, n)
    return {
        "n_stimuli": len(stims),
        "pearson_human": metrics.pearson(p_model, hp),
        "spearman_human": metrics.spearman(p_model, hp),
        "accuracy_model": float(np.mean((p_model >= 0.5) == lab)),
        "accuracy_human": float(np.mean(corr)),
        "auc_model": metrics.auc(lab, p_model) if 0 < lab.sum() < lab.size else float("nan"),
        "auc_human": metrics.auc(lab, hp) if 0 < lab.sum() < lab.size else float("nan"),
        "noise_ceiling_pearson": float(math.sqrt(max(sh["reliability"], 0.0))),
        "split_half_reliability": sh["reliability"],
        "targets": {"pearson": 0.85, "accuracy": 0.763},
    }


def physion_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="fallrisk physion", description="fit the push field to Physion towers")
    ap.add_argument("dir", nargs="?", default=None, help="physion_towers folder (default: the shared data)")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--out", required=True)
    ap.add_argument("--fit", default=",".join(DEFAULT_FIT))
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--method", choices=("lbfgs", "adam"), default="lbfgs")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N stimuli (quick runs)")
    ap.add_argument("--friction", default="static", choices=("static", "dynamic", "mean"))
    ap.add_argument("--seed", type=int, default=0, help="seed of the fold assignment (robustness checks)")
    a = ap.parse_args(argv)
    if a.folds < 2:
        raise InputError("--folds must be >= 2 (held-out predictions need a fold to hold out)")
    stims = load_physion(a.dir, friction=a.friction)
    if a.limit:
        stims = stims[:a.limit]
    if len(stims) < a.folds:
        raise InputError(f"--folds {a.folds}: only {len(stims)} stimuli")
    fit_names = [n.strip() for n in a.fit.split(",") if n.strip()]
    calibrate.fit_mask(fit_names)
    cfg = physion_config()
    res = run_cv(stims, cfg, a.folds, fit_names, a.steps, seed=a.seed, progress=True, method=a.method)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "predictions.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["stim_name", "p_model", "fold"])
        for s, p, f in zip(stims, res["p_model"], res["fold"]):
            w.writerow([s.name, f"{p:.6f}", int(f)])
    summ = summarize(stims, res["p_model"])
    summ["per_fold_params"] = res["per_fold"]
    summ["fit"] = fit_names
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    from fallrisk_jax.report.figures import roc_figure, scatter_model_human, split_half_figure
    hp = np.array([s.human_p_yes for s in stims])
    lab = np.array([s.target_hit_zone_label for s in stims])
    scatter_model_human(res["p_model"], hp, out / "model_vs_human.png", "Physion towers (held-out)")
    if 0 < lab.sum() < lab.size:
        roc_figure(lab, {"model": res["p_model"], "human": hp}, out / "roc.png")
    split_half_figure(hp, [s.c for s in stims], out / "split_half.png")
    print(f"Physion towers, {len(stims)} stimuli, {a.folds}-fold held-out: Pearson {summ['pearson_human']:.3f} "
          f"Spearman {summ['spearman_human']:.3f} accuracy {summ['accuracy_model']:.3f} "
          f"(human {summ['accuracy_human']:.3f}; noise ceiling r {summ['noise_ceiling_pearson']:.3f}; "
          f"targets r >= 0.85, acc >= 0.763)")
    return 0

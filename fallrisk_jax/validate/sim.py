"""MuJoCo Monte-Carlo validator: simulate a ``SceneSpec`` under a disturbance field and count falls.

Optional extra ``sim`` (``pip install 'fallrisk_jax[sim]'``); ``mujoco`` is imported lazily.

It reproduces the oracle of ``../shared/data/oracle_dev*`` (its SUMMARY.md; the disturbances and the fall
criterion as ``../shared/notes/physics-sim.md`` states them, constants in ``validate.quake``):

* MuJoCo, dt 0.002, implicitfast, elliptic cones, impratio 3, solref (0.004, 1), solimp (0.95, 0.99, 0.001),
  50 iterations, multiccd. Objects' geoms have priority 1 so their own friction applies.
* Floor = a thick static box (an upright cylinder on a *plane* is launched upward in MuJoCo 4.0.1);
  furniture solids = static boxes; objects = free bodies (box / upright cylinder) with their mass & friction.
* The scene settles 0.5 s once (deterministic), every trial starts from that state, runs its disturbance, then
  at most 1.5 s more (stops early when everything is at rest).
* fell = COM ends >= 0.2 m lower than after settling, or ends outside its support's footprint (a furniture
  surface polygon; for a stack, the supporting object's final top face; never for the floor);
  topple = tilt > 45 deg and not fell. Wilson 95 % intervals.

Fields (``field`` string, extra keyword parameters override the defaults): ``fallrisk_jax.validate.quake``
(field strings, quake records, gusts, every constant of the reference disturbances); the MuJoCo model:
``fallrisk_jax.validate.model``.
"""
from __future__ import annotations

import csv
import math
import multiprocessing as mp
from pathlib import Path

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.fitting.metrics import wilson
from fallrisk_jax.geom2d import circle_polygon, inside_convex, rect_polygon
from fallrisk_jax.report.atomic import atomic_path
from fallrisk_jax.scene.spec import SceneSpec
from fallrisk_jax.validate.model import (
    FOOT_HALF,
    FOOT_R,
    HAND_HALF,
    HAND_R,
    PARK,
    _mujoco,
    build_mjcf,
    passer_furniture,
)
from fallrisk_jax.validate.quake import (
    DT,
    FALL_DROP,
    POST_S,
    SETTLE_S,
    TOPPLE_DEG,
    FieldConfig,
    G,
    gust_factor,
    parse_field,
    quake_accel,
    wind_direction,
)

__all__ = ["DT", "FieldConfig", "SceneSim", "agreement", "build_mjcf", "parse_field", "quake_accel",
           "simulate", "wilson", "write_calib"]

# ----------------------------------------------------------------------------------------------------------
# a simulator for one scene (one per worker process)
# ----------------------------------------------------------------------------------------------------------
class SceneSim:
    def __init__(self, spec: SceneSpec, field: FieldConfig):
        mj = _mujoco()
        self.mj = mj
        self.spec = spec
        self.field = field
        self.limbs = field.kind == "human"
        self.m = mj.MjModel.from_xml_string(build_mjcf(spec, limbs=self.limbs))
        self.d = mj.MjData(self.m)
        m = self.m
        n = len(spec.objects)
        self.n = n
        self.bid = np.array([mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, f"obj_{i}") for i in range(n)], int)
        self.qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.bid], int)
        self.dadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.bid], int)
        self.lin_idx = (self.dadr[:, None] + np.arange(3)[None, :]).reshape(-1, 3)
        self.ang_idx = self.lin_idx + 3
        self.names = [o.name for o in spec.objects]
        self.index = {o.name: i for i, o in enumerate(spec.objects)}
        if self.limbs:
            self.limb_q = []  # (qposadr of x, dofadr of x, actuator id of x, geom id)
            for k, _ in enumerate(passer_furniture(spec)):
                for limb in ("hand", "foot"):
                    j = mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, f"{limb}_{k}_x")
                    a = mj.mj_name2id(m, mj.mjtObj.mjOBJ_ACTUATOR, f"{limb}_{k}_x_v")
                    g = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"{limb}_{k}_g")
                    self.limb_q.append((m.jnt_qposadr[j], m.jnt_dofadr[j], a, g))
            self._park()
        self.gravity0 = np.array([0.0, 0.0, -G])
        # settle once
        mj.mj_forward(m, self.d)
        self._steps(int(round(SETTLE_S / DT)))
        self.d.time = 0.0
        self.q0 = self.d.qpos.copy()
        self.v0 = np.zeros_like(self.d.qvel)
        mj.mj_forward(m, self.d)
        self.com0 = self.d.xipos[self.bid].copy()
        self.baseline = None

    # -- helpers ------------------------------------------------------------------------------------------
    def _park(self):
        for li, (qa, _, _, _) in enumerate(self.limb_q):
            self.d.qpos[qa:qa + 3] = (PARK + 5.0 * li, PARK, 5.0)
        for _li, (_, da, aid, _) in enumerate(self.limb_q):
            self.d.qvel[da:da + 3] = 0.0
            self.d.ctrl[aid:aid + 3] = 0.0

    def _steps(self, k: int):
        for _ in range(k):
            self.mj.mj_step(self.m, self.d)

    def _reset(self):
        self.d.qpos[:] = self.q0
        self.d.qvel[:] = 0.0
        self.d.qacc_warmstart[:] = 0.0
        self.d.xfrc_applied[:] = 0.0
        if self.d.ctrl.size:
            self.d.ctrl[:] = 0.0
        self.d.time = 0.0
        self.m.opt.gravity[:] = self.gravity0
        self.mj.mj_forward(self.m, self.d)

    def _at_rest(self) -> bool:
        v = self.d.qvel
        lin, ang = v[self.lin_idx], v[self.ang_idx]
        return bool(np.abs(lin).max() < 0.005 and np.abs(ang).max() < 0.05)

    def _post(self):
        self.m.opt.gravity[:] = self.gravity0
        self.d.xfrc_applied[:] = 0.0
        for _ in range(int(round(POST_S / DT)) // 25):
            self._steps(25)
            if self.n == 0 or self._at_rest():
                break

    def _outcome(self) -> tuple[np.ndarray, np.ndarray]:
        d, spec = self.d, self.spec
        com = d.xipos[self.bid]
        fell = np.zeros(self.n, bool)
        topple = np.zeros(self.n, bool)
        for i, o in enumerate(spec.objects):
            drop = self.com0[i, 2] - com[i, 2]
            off = False
            s = spec.surface(o.support)
            if not s.unbounded:
                if s.on_object:
                    j = self.index[s.owner]
                    so = spec.objects[j]
                    xm = d.xmat[self.bid[j]].reshape(3, 3)
                    yaw = math.atan2(xm[1, 0], xm[0, 0])
                    cx, cy = d.xipos[self.bid[j], :2]
                    poly = rect_polygon(cx, cy, so.size[0], so.size[1], yaw) if so.shape == "box" \
                        else circle_polygon(cx, cy, so.size[0] / 2)
                else:
                    poly = s.polygon
                off = not inside_convex(poly, com[i, :2])[0]
            fell[i] = drop >= FALL_DROP or off
            cz = float(np.clip(d.xmat[self.bid[i]][8], -1, 1))
            topple[i] = (not fell[i]) and math.degrees(math.acos(cz)) > TOPPLE_DEG
        return fell, topple

    # -- fields -------------------------------------------------------------------------------------------
    def trial(self, seed) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        kind = self.field.kind
        if kind == "human":
            plan = self._human_plan(rng)
            if plan is None:
                return self.undisturbed()
        self._reset()
        if kind == "earthquake":
            self._earthquake(rng)
        elif kind == "wind":
            self._wind(rng)
        else:
            self._human(plan)
        self._post()
        return self._outcome()

    def undisturbed(self):
        if self.baseline is None:
            self._reset()
            self._post()
            self.baseline = self._outcome()
        return self.baseline[0].copy(), self.baseline[1].copy()

    def _earthquake(self, rng):
        p = self.field.params
        acc = quake_accel(rng, p["pga_g"], DT, p["duration"], p["f_lo"], p["f_hi"], p["zeta_g"],
                          p["hp_ratio"], p["zeta_f"], p["ramp"], p["strong"], p["decay_rate"])
        grav = self.m.opt.gravity
        for k in range(len(acc)):
            grav[0] = -acc[k, 0]
            grav[1] = -acc[k, 1]
            self.mj.mj_step(self.m, self.d)
        grav[:] = self.gravity0

    def _wind(self, rng):
        """physics-sim.md's wind (constants: ``validate.quake.WIND``)."""
        p = self.field.params
        mj, m, d = self.mj, self.m, self.d
        n = int(round(p["duration"] / DT))
        th = wind_direction(rng, p["direction_deg"], p["jitter_deg"])
        speed = p["speed"] * gust_factor(rng, n, DT, p["gust"], p["tau"], p["ramp"])
        dvec = np.array([math.cos(th), math.sin(th), 0.0])
        every = int(p["area_every"])
        coef = np.zeros(self.n)
        for k in range(n):
            if k % every == 0:
                coef = self.drag_coefficients(dvec)
            vrel = speed[k] * dvec[None, :] - d.qvel[self.lin_idx]
            vrel[:, 2] = 0.0  # horizontal drag
            d.xfrc_applied[self.bid, :3] = (coef * np.sqrt((vrel * vrel).sum(axis=1)))[:, None] * vrel
            mj.mj_step(m, d)
        d.xfrc_applied[:] = 0.0

    def drag_coefficients(self, dvec: np.ndarray) -> np.ndarray:
        """``0.5 rho C_d A x exposure`` per object for wind along the unit vector ``dvec``, at the current
        pose: A the projected area normal to the wind, exposure the share of the five upwind shelter rays
        that hit nothing within ``ray_reach``."""
        p = self.field.params
        mj, m, d = self.mj, self.m, self.d
        objs = self.spec.objects
        cd = np.array([o.cd for o in objs])
        shape = np.array([{"box": 0, "cylinder": 1}.get(o.shape, 2) for o in objs])
        sz = np.array([o.size for o in objs], float).reshape(-1, 3)
        face = np.stack([sz[:, 1] * sz[:, 2], sz[:, 0] * sz[:, 2], sz[:, 0] * sz[:, 1]], axis=1)
        r, h = sz[:, 0] / 2, sz[:, 2]
        side = np.array([-dvec[1], dvec[0], 0.0])
        R = d.xmat[self.bid].reshape(-1, 3, 3)
        cw = np.abs(np.einsum("nij,i->nj", R, dvec))  # |wind . body axis j|
        cs = np.abs(np.einsum("nij,i->nj", R, side))
        cv = np.abs(R[:, 2, :])
        # projected area normal to the wind and half-extents across it and upward, at the current pose
        a_cyl = 2 * r * h * np.sqrt(np.clip(1 - cw[:, 2] ** 2, 0, 1)) + np.pi * r * r * cw[:, 2]
        area = np.select([shape == 0, shape == 1], [(cw * face).sum(axis=1), a_cyl], np.pi * r * r)
        hw = np.select([shape == 0, shape == 1],
                       [0.5 * (cs * sz).sum(axis=1),
                        r * np.sqrt(np.clip(1 - cs[:, 2] ** 2, 0, 1)) + 0.5 * h * cs[:, 2]], r)
        hh = np.select([shape == 0, shape == 1],
                       [0.5 * (cv * sz).sum(axis=1),
                        r * np.sqrt(np.clip(1 - cv[:, 2] ** 2, 0, 1)) + 0.5 * h * cv[:, 2]], r)
        com = d.xipos[self.bid]
        up, gid, frac = -dvec, np.zeros(1, np.int32), p["ray_frac"]
        expo = np.zeros(self.n)
        for i in range(self.n):
            clear = 0
            for off in (np.zeros(3), frac * hw[i] * side, -frac * hw[i] * side,
                        np.array([0.0, 0.0, frac * hh[i]]), np.array([0.0, 0.0, -frac * hh[i]])):
                dist = mj.mj_ray(m, d, com[i] + off, up, None, 1, int(self.bid[i]), gid)
                clear += not (0.0 <= dist <= p["ray_reach"])
            expo[i] = clear / 5.0
        return 0.5 * p["rho"] * cd * area * expo

    def _human_plan(self, rng):
        """Random pass-bys; None when no limb can touch any object (the trial is then exactly undisturbed)."""
        p = self.field.params
        plan = []
        objs = self.spec.objects
        c = np.array([o.center for o in objs], float).reshape(-1, 3)
        rb = np.array([0.5 * math.sqrt(o.size[0] ** 2 + o.size[1] ** 2 + o.size[2] ** 2) for o in objs])
        touch = False
        for _k, f in enumerate(passer_furniture(self.spec)):
            from fallrisk_jax.scene.spec import SIDES  # noqa: PLC0415
            side = f.open_sides[rng.integers(len(f.open_sides))]
            ei = SIDES.index(side)
            a, b = f.footprint[ei], f.footprint[(ei + 1) % 4]
            e = b - a
            L = float(np.linalg.norm(e))
            along = e / L
            n_out = np.array([along[1], -along[0]])  # CCW polygon: outward normal
            base = a + rng.uniform(0, 1) * e + rng.uniform(*p["offset"]) * n_out
            sense = 1.0 if rng.uniform() < 0.5 else -1.0
            for limb in ("hand", "foot"):
                if limb == "hand":
                    speed, z, radius, half = (rng.uniform(*p["hand_speed"]), rng.uniform(*p["hand_z"]),
                                              HAND_R, HAND_HALF)
                else:
                    speed, z, radius, half = (rng.uniform(*p["foot_speed"]), rng.uniform(*p["foot_z"]),
                                              FOOT_R, FOOT_HALF)
                sw = math.radians(rng.uniform(*p["swing_deg"]))
                dirv = math.cos(sw) * sense * along - math.sin(sw) * n_out
                start = np.array([base[0], base[1], z])
                vel = np.array([dirv[0] * speed, dirv[1] * speed, 0.0])
                end = start + vel * p["duration"]
                plan.append((limb, start, vel))
                # conservative reach test: segment start-end vs object bounding spheres
                if len(objs):
                    seg = end - start
                    t = np.clip(((c - start) @ seg) / max(seg @ seg, 1e-12), 0, 1)
                    dist = np.linalg.norm(c - (start + t[:, None] * seg), axis=1)
                    if np.any(dist <= rb + radius + half + 0.02):
                        touch = True
        return plan if touch else None

    def _human(self, plan):
        p = self.field.params
        mj, m, d = self.mj, self.m, self.d
        for (limb, start, vel), (qa, da, aid, g) in zip(plan, self.limb_q, strict=True):
            d.qpos[qa:qa + 3] = start
            d.qvel[da:da + 3] = vel
            d.ctrl[aid:aid + 3] = vel
            if limb == "foot":
                yaw = math.atan2(vel[1], vel[0])
                # capsule axis (local z) -> horizontal along the motion: rotate about y by 90 deg then yaw
                qy = np.array([math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0])
                qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
                q = np.zeros(4)
                mj.mju_mulQuat(q, qz, qy)
                m.geom_quat[g] = q
        mj.mj_forward(m, d)
        self._steps(int(round(p["duration"] / DT)))
        self._park()


# ----------------------------------------------------------------------------------------------------------
# Monte Carlo driver
# ----------------------------------------------------------------------------------------------------------
_W: SceneSim | None = None


def _init_worker(spec, field):
    global _W
    _W = SceneSim(spec, field)


def _run_trial(seed):
    f, t = _W.trial(seed)
    return f, t


def simulate(spec: SceneSpec, field: str, trials: int, seed: int = 0, workers: int = 2,
             progress: bool = True, **field_params) -> dict:
    """Monte-Carlo P(fall): ``{object name: (p_fall, ci95_lo, ci95_hi, p_topple)}``.

    Trial ``i`` uses ``SeedSequence(seed).spawn(trials)[i]``, so results do not depend on ``workers``.
    """
    if trials < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    cfg = parse_field(field, **field_params)
    seeds = np.random.SeedSequence(seed).spawn(trials)
    try:
        from tqdm import tqdm  # noqa: PLC0415
    except ImportError:  # pragma: no cover
        def tqdm(x, **k):
            return x
    bar = dict(total=trials, desc=f"{spec.name} {field}", disable=not progress, unit="trial")
    if workers <= 1:
        sim = SceneSim(spec, cfg)
        res = [sim.trial(s) for s in tqdm(seeds, **bar)]
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(spec, cfg)) as pool:
            res = list(tqdm(pool.imap(_run_trial, seeds, chunksize=max(1, trials // (workers * 8))), **bar))
    fell = np.array([r[0] for r in res]).reshape(trials, -1)
    top = np.array([r[1] for r in res]).reshape(trials, -1)
    out = {}
    for i, o in enumerate(spec.objects):
        k = int(fell[:, i].sum())
        lo, hi = wilson(k, trials)
        out[o.name] = (k / trials, lo, hi, float(top[:, i].mean()))
    return out


# ----------------------------------------------------------------------------------------------------------
# comparison, calib export, CLI
# ----------------------------------------------------------------------------------------------------------
def agreement(sim: dict, truth: dict) -> dict:
    """Share of objects whose stored p_fall lies in the simulated CI, share whose two CIs overlap, and the
    largest ``|p_sim - p_stored|`` (the issue's bar: overlap for >= 90 % of the objects, none over 0.25)."""
    rows = []
    for name, (p, lo, hi, _) in sim.items():
        if name not in truth:
            continue
        t = truth[name]
        tlo, thi = t["ci95"]
        rows.append((name, p, t["p_fall"], lo <= t["p_fall"] <= hi, not (hi < tlo or thi < lo)))
    n = len(rows)
    return {"n": n, "truth_in_sim_ci": sum(r[3] for r in rows) / max(n, 1),
            "ci_overlap": sum(r[4] for r in rows) / max(n, 1),
            "max_abs_diff": max((abs(r[1] - r[2]) for r in rows), default=0.0), "rows": rows}


def write_calib(sim: dict, scene: str, field: str, trials: int, out: Path) -> list[Path]:
    """A simulated panel in the calib formats (calib/README.md): judgments and pairwise choices."""
    out.mkdir(parents=True, exist_ok=True)
    jp = out / f"judgments_{field}.csv"
    with atomic_path(jp) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene", "object", "p_yes", "n_raters"])
        for name, (p, *_r) in sim.items():
            w.writerow([scene, name, f"{p:.6g}", trials])
    pp = out / f"pairs_{field}.csv"
    names = list(sim)
    with atomic_path(pp) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["participant", "scene", "a", "b", "winner"])
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                a, b = names[i], names[j]
                pa, pb = sim[a][0], sim[b][0]
                if pa != pb:  # a tie is no choice
                    w.writerow([f"sim_{field}", scene, a, b, a if pa > pb else b])
    return [jp, pp]

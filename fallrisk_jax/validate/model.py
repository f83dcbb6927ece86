"""MJCF text for a ``SceneSpec`` (the validator's MuJoCo model); ``mujoco`` is imported lazily."""
from __future__ import annotations

import math

from fallrisk_jax.config import DEFAULT_FRICTION, PhysicsConfig
from fallrisk_jax.errors import InputError
from fallrisk_jax.scene.spec import SceneSpec
from fallrisk_jax.validate.quake import DT


def _mujoco():
    try:
        import mujoco  # noqa: PLC0415
    except ImportError:  # pragma: no cover - depends on the install
        raise InputError("the validator needs MuJoCo: pip install 'fallrisk_jax[sim]' "
                         "(or pip install mujoco)") from None
    return mujoco


HAND_R, HAND_HALF, HAND_MASS = 0.04, 0.05, 0.5
FOOT_R, FOOT_HALF, FOOT_MASS = 0.045, 0.10, 1.0
PARK = 1000.0  # limbs wait far away


def _quat_yaw(yaw: float) -> str:
    return f"{math.cos(yaw / 2):.9g} 0 0 {math.sin(yaw / 2):.9g}"


def passer_furniture(spec: SceneSpec) -> list:
    return [f for f in spec.furniture if f.open_sides]


WALL_T, WALL_H = 0.1, 2.5  # room walls: thickness and height (m)


def wall_geoms(room_size: tuple[float, float]) -> list[str]:
    """Four static boxes whose inner faces stand at ``x = +-sx/2``, ``y = +-sy/2`` (``scene.walls``)."""
    sx, sy = room_size
    out = []
    for k, (cx, cy, hx, hy) in enumerate([(sx / 2 + WALL_T / 2, 0.0, WALL_T / 2, sy / 2 + WALL_T),
                                          (-sx / 2 - WALL_T / 2, 0.0, WALL_T / 2, sy / 2 + WALL_T),
                                          (0.0, sy / 2 + WALL_T / 2, sx / 2 + WALL_T, WALL_T / 2),
                                          (0.0, -sy / 2 - WALL_T / 2, sx / 2 + WALL_T, WALL_T / 2)]):
        out.append(f'    <geom name="wall_{k}" type="box" pos="{cx:.9g} {cy:.9g} {WALL_H / 2:.9g}" '
                   f'size="{hx:.9g} {hy:.9g} {WALL_H / 2:.9g}" '
                   f'friction="{DEFAULT_FRICTION:.6g} 0.005 0.0001" contype="1" conaffinity="1"/>')
    return out


def build_mjcf(spec: SceneSpec, limbs: bool = False,
               rolling_resistance: float = PhysicsConfig.rolling_resistance,
               walls: bool | None = None) -> str:
    """MJCF text for ``spec`` (objects are bodies ``obj_<i>``; limbs ``hand_<k>``/``foot_<k>`` if asked).

    A sphere rolls against ``rolling_resistance`` (force / weight), the engine's
    ``physics.rolling_resistance``. ``walls`` (default: ``spec.room_walls``) stands walls at the room's bounds
    (the stored truth's rooms have none)."""
    lo, hi = spec.bounds()
    if spec.room_size is not None:
        hx, hy = spec.room_size[0] / 2 + 2.0, spec.room_size[1] / 2 + 2.0
    else:
        hx = hy = max(abs(lo[0]), abs(hi[0]), abs(lo[1]), abs(hi[1]), 3.0) + 5.0
    out = ['<mujoco model="fallrisk_sim">',
           f'  <option timestep="{DT}" integrator="implicitfast" cone="elliptic" impratio="3" '
           'iterations="50">',
           '    <flag multiccd="enable"/>', '  </option>',
           '  <default><geom solref="0.004 1" solimp="0.95 0.99 0.001" condim="3"/></default>',
           '  <worldbody>',
           f'    <geom name="floor" type="box" pos="0 0 -0.05" size="{hx:.6g} {hy:.6g} 0.05" '
           f'friction="{spec.floor_friction:.6g} 0.005 0.0001" contype="1" conaffinity="1"/>']
    if (spec.room_walls if walls is None else walls) and spec.room_size is not None:
        out += wall_geoms(spec.room_size)
    for fi, f in enumerate(spec.furniture):
        sf = [spec.surface(s).friction for s in f.surfaces]
        fr = next((x for x in sf if x is not None), DEFAULT_FRICTION)
        for si, s in enumerate(f.solids):
            c, sz = s.center, s.size
            out.append(f'    <geom name="f{fi}_{si}" type="box" pos="{c[0]:.9g} {c[1]:.9g} {c[2]:.9g}" '
                       f'quat="{_quat_yaw(s.yaw)}" size="{sz[0] / 2:.9g} {sz[1] / 2:.9g} {sz[2] / 2:.9g}" '
                       f'friction="{fr:.6g} 0.005 0.0001" contype="1" conaffinity="1"/>')
    for i, o in enumerate(spec.objects):
        mass = o.base_mass
        friction = f"{o.friction:.6g} 0.005 0.0001"
        if o.shape == "box":
            geom = f'type="box" size="{o.size[0] / 2:.9g} {o.size[1] / 2:.9g} {o.size[2] / 2:.9g}"'
        elif o.shape == "sphere":
            # condim 6 adds rolling friction, a torque of (coefficient, in metres) x normal force: c_rr r
            r = o.size[0] / 2
            geom = f'type="sphere" size="{r:.9g}" condim="6"'
            friction = f"{o.friction:.6g} 0.005 {rolling_resistance * r:.6g}"
        else:
            geom = f'type="cylinder" size="{o.size[0] / 2:.9g} {o.size[2] / 2:.9g}"'
        c = o.center
        out.append(f'    <body name="obj_{i}" pos="{c[0]:.9g} {c[1]:.9g} {c[2]:.9g}" '
                   f'quat="{_quat_yaw(o.yaw)}">')
        out.append('      <freejoint/>')
        out.append(f'      <geom name="og_{i}" {geom} mass="{mass:.9g}" friction="{friction}" '
                   f'priority="1" contype="3" conaffinity="3"/>')
        out.append('    </body>')
    acts = []
    if limbs:
        for k, _ in enumerate(passer_furniture(spec)):
            for limb, r, half, mass in (("hand", HAND_R, HAND_HALF, HAND_MASS),
                                        ("foot", FOOT_R, FOOT_HALF, FOOT_MASS)):
                nm = f"{limb}_{k}"
                quat = "1 0 0 0" if limb == "hand" else "0.70710678 0 0.70710678 0"  # foot along x
                out.append(f'    <body name="{nm}" pos="0 0 0" gravcomp="1">')
                for ax, v in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")):
                    out.append(f'      <joint name="{nm}_{ax}" type="slide" axis="{v}" damping="0"/>')
                out.append(f'      <geom name="{nm}_g" type="capsule" size="{r} {half}" quat="{quat}" '
                           f'mass="{mass}" contype="2" conaffinity="0"/>')
                out.append('    </body>')
                for ax in "xyz":
                    acts.append(f'    <velocity name="{nm}_{ax}_v" joint="{nm}_{ax}" kv="{400 * mass:.6g}" '
                                f'forcelimited="true" forcerange="-300 300"/>')
    out.append('  </worldbody>')
    if acts:
        out += ['  <actuator>'] + acts + ['  </actuator>']
    out.append('</mujoco>')
    return "\n".join(out)

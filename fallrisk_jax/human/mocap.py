"""Motion-capture loaders (host-only) and the derived body-part statistics for the secondary motion field.

All loaders return ``MocapTrial(positions [F, M, 3] metres z-up, names [M], rate_hz)``. Units come from
the file when it states them (TRC ``Units``, C3D ``POINT:UNITS``) and are otherwise detected from the body
size (a standing person is 1-2.2 m tall); the up axis is detected as the axis of largest within-frame
extent. Gaps (NaN / missing frames) are linearly interpolated with a warning. Problems raise
``InputError`` with a one-line message.
"""
from __future__ import annotations

import re
import sys
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fallrisk_jax.errors import InputError

__all__ = ["MocapTrial", "load_trial", "load_trc", "load_c3d", "load_bvh", "load_npz", "derive_body_model",
           "BodyStats", "PartStats", "mocap_main", "HAND_SPEED_EDGES", "FOOT_SPEED_EDGES", "N_SWING_BINS"]

_UNIT_SCALE = {"mm": 1e-3, "millimeters": 1e-3, "cm": 1e-2, "m": 1.0, "meters": 1.0, "metres": 1.0}
HAND_SPEED_EDGES = np.arange(0.0, 4.51, 0.5)        # m/s
FOOT_SPEED_EDGES = np.arange(0.0, 6.51, 0.5)
N_SWING_BINS = 8                                     # 45 deg bins, bin 0 centred on the walking direction


class MocapTrial(NamedTuple):
    positions: np.ndarray      # [F, M, 3] metres, z up, floor at z = 0
    names: tuple
    rate_hz: float


# ----------------------------------------------------------------------------------------------------------
# normalisation
# ----------------------------------------------------------------------------------------------------------
def _scale_from_units(units, where):
    if units is None:
        return None
    u = str(units).strip().lower()
    if u not in _UNIT_SCALE:
        raise InputError(f"{where}: unknown units {units!r}; give mm, cm or m")
    return _UNIT_SCALE[u]


def _detect_scale(pos, where):
    ext = np.nanmax(pos, axis=1) - np.nanmin(pos, axis=1)           # [F, 3]
    h = float(np.nanmedian(np.nanmax(ext, axis=1)))
    for scale in (1.0, 1e-2, 1e-3):
        if 0.8 <= h * scale <= 2.5:
            return scale
    raise InputError(f"{where}: cannot tell the units (body extent {h:.4g} in file units); "
                     "state them (units='mm'|'cm'|'m')")


def _interpolate_gaps(pos, names, where):
    F, M, _ = pos.shape
    bad = ~np.isfinite(pos).all(axis=2)                              # [F, M]
    full = bad.all(axis=0)
    if full.any():
        keep = ~full
        pos, names, bad = pos[:, keep], tuple(n for n, k in zip(names, keep, strict=False) if k), bad[:, keep]
    if bad.any():
        n_gap = int(bad.sum())
        warnings.warn(f"{where}: {n_gap} missing marker samples interpolated", stacklevel=3)
        t = np.arange(F)
        for m in np.flatnonzero(bad.any(axis=0)):
            ok = ~bad[:, m]
            for a in range(3):
                pos[:, m, a] = np.interp(t, t[ok], pos[ok, m, a])
    return pos, names


def _to_z_up(pos, up_axis):
    if up_axis is None:
        ext = np.nanmax(pos, axis=1) - np.nanmin(pos, axis=1)
        up_axis = "xyz"[int(np.argmax(np.nanmedian(ext, axis=0)))]
    up_axis = up_axis.lower()
    if up_axis == "z":
        return pos
    if up_axis == "y":      # rotate +90 deg about x: (x, y, z) -> (x, -z, y)
        return np.stack([pos[..., 0], -pos[..., 2], pos[..., 1]], axis=-1)
    if up_axis == "x":      # (x, y, z) -> (y, z, x)
        return np.stack([pos[..., 1], pos[..., 2], pos[..., 0]], axis=-1)
    raise InputError(f"unknown up axis {up_axis!r}; give --up x, y or z")


def _finish(pos, names, rate, where, units=None, up_axis=None):
    pos = np.asarray(pos, np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 3:
        raise InputError(f"{where}: expected positions [frames>=3, markers, 3], got {pos.shape}; "
                         "give a trial of at least 3 frames of 3-D marker positions")
    if not rate or rate <= 0:
        raise InputError(f"{where}: missing or invalid frame rate; give the rate in the file "
                         f"(DataRate, rate_hz)")
    scale = _scale_from_units(units, where)
    pos, names = _interpolate_gaps(pos, tuple(names), where)
    if pos.shape[1] == 0:
        raise InputError(f"{where}: no marker has any valid sample; give a trial with labelled markers")
    pos = pos * (scale if scale is not None else _detect_scale(pos, where))
    pos = _to_z_up(pos, up_axis)
    floor = float(np.percentile(pos[:, :, 2].min(axis=1), 1))
    if not -0.05 <= floor <= 0.15:      # the lab origin is not on the floor: put the lowest marker there
        pos[..., 2] -= floor
    return MocapTrial(pos, tuple(str(n) for n in names), float(rate))


# ----------------------------------------------------------------------------------------------------------
# loaders
# ----------------------------------------------------------------------------------------------------------
def load_trc(path, units=None, up_axis="z"):
    path = Path(path)
    lines = path.read_text().splitlines()
    if len(lines) < 6:
        raise InputError(f"{path.name}: not a TRC file (too short: {len(lines)} lines, a TRC has a 5-line "
                         f"header then frames); export the trial as TRC from the capture software")
    keys, vals = lines[1].split("\t"), lines[2].split("\t")
    head = dict(zip([k.strip() for k in keys], [v.strip() for v in vals], strict=False))
    try:
        rate = float(head.get("DataRate") or head.get("CameraRate"))
    except (TypeError, ValueError):
        raise InputError(f"{path.name}: TRC header has no DataRate; add the frame rate to its "
                         f"header") from None
    units = units or head.get("Units")
    names = [n.strip() for n in lines[3].split("\t")[2:] if n.strip()]
    rows = []
    for ln in lines[5:]:
        if not ln.strip():
            continue
        f = ln.split("\t")[2:2 + 3 * len(names)]
        f = f + [""] * (3 * len(names) - len(f))
        rows.append([float(x) if x.strip() else np.nan for x in f])
    pos = np.asarray(rows, np.float64).reshape(len(rows), len(names), 3)
    return _finish(pos, names, rate, path.name, units, up_axis)


_DERIVED_RE = re.compile(r"angles?$|power$|force$|moment$|GRF$|centreofmass", re.IGNORECASE)


def load_c3d(path, units=None, up_axis="z"):
    import ezc3d

    path = Path(path)
    try:
        c = ezc3d.c3d(str(path))
    except Exception as e:  # noqa: BLE001 - ezc3d raises plain RuntimeError
        raise InputError(f"{path.name}: cannot read C3D ({e})") from None
    p = c["parameters"]["POINT"]
    names = list(p["LABELS"]["value"])
    pts = np.asarray(c["data"]["points"][:3], np.float64)           # [3, M, F]
    pos = np.transpose(pts, (2, 1, 0))
    res = c["data"].get("meta_points", {}).get("residuals")
    if res is not None:
        pos[np.transpose(np.asarray(res)[0]) < 0] = np.nan
    pos[(pos == 0).all(axis=2)] = np.nan
    units = units or (p["UNITS"]["value"][0] if "UNITS" in p and len(p["UNITS"]["value"]) else None)
    rate = (float(np.ravel(p["RATE"]["value"])[0]) if "RATE" in p
            else float(c["header"]["points"]["frame_rate"]))
    # modelled outputs stored as POINTs (Plug-in-Gait angles, forces, moments, powers) are not markers
    derived = set()
    for grp in ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS"):
        if grp in p:
            derived |= {str(v) for v in p[grp]["value"]}
    names = names[:pos.shape[1]]
    keep = [i for i, n in enumerate(names) if n not in derived and not _DERIVED_RE.search(n)]
    return _finish(pos[:, keep], [names[i] for i in keep], rate, path.name, units, up_axis)


def load_npz(path, units="m", up_axis=None):
    path = Path(path)
    fix = "save with numpy.savez(path, positions=[frames, joints, 3], rate_hz=rate)"
    try:
        d = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise InputError(f"{path.name}: not a readable npz ({type(e).__name__}: {e}); {fix}") from None
    if not hasattr(d, "files") or "positions" not in d:
        raise InputError(f"{path.name}: npz needs 'positions' [frames, joints, 3]; {fix}")
    pos = d["positions"]
    names = list(d["names"]) if "names" in d else [f"j{i}" for i in range(pos.shape[1])]
    names = names[-pos.shape[1]:]           # CMU files start with the trial id
    if "t" in d and len(d["t"]) > 1:
        rate = 1.0 / float(np.median(np.diff(d["t"])))
    elif "rate_hz" in d:
        rate = float(d["rate_hz"])
    else:
        raise InputError(f"{path.name}: npz needs 't' or 'rate_hz'; {fix}")
    up = up_axis or (str(d["up_axis"]) if "up_axis" in d else None)
    return _finish(pos, names, rate, path.name, units, up)


def _euler(order, angles_deg):
    """Rotation matrices [F, 3, 3] for intrinsic rotations in BVH channel order."""
    out = np.broadcast_to(np.eye(3), (angles_deg.shape[0], 3, 3)).copy()
    for ax, a in zip(order, np.deg2rad(angles_deg.T), strict=True):
        c, s = np.cos(a), np.sin(a)
        R = np.zeros((len(a), 3, 3))
        i = "XYZ".index(ax)
        j, k = (i + 1) % 3, (i + 2) % 3
        R[:, i, i] = 1
        R[:, j, j], R[:, j, k], R[:, k, j], R[:, k, k] = c, -s, s, c
        out = out @ R
    return out


def load_bvh(path, units=None, up_axis="y"):
    path = Path(path)
    tok = path.read_text().split()
    if not tok or tok[0] != "HIERARCHY":
        raise InputError(f"{path.name}: not a BVH file (no HIERARCHY at its start); export the motion as BVH")
    joints, stack, i, nch = [], [], 1, 0     # joint: name, parent, offset, channels, ch_start
    while tok[i] != "MOTION":
        t = tok[i]
        if t in ("ROOT", "JOINT", "End"):
            name = tok[i + 1] if t != "End" else f"{joints[stack[-1]][0]}_end"
            joints.append([name, stack[-1] if stack else -1, None, [], nch])
            i += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[-1][2] = np.array([float(x) for x in tok[i + 1:i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            joints[-1][3] = tok[i + 2:i + 2 + n]
            joints[-1][4] = nch
            nch += n
            i += 2 + n
        else:
            raise InputError(f"{path.name}: unexpected BVH token {t!r}")
    nf = int(tok[i + 2])
    dt = float(tok[i + 5])
    data = np.asarray(tok[i + 6:i + 6 + nf * nch], np.float64).reshape(nf, nch)
    glob_R, glob_p = [], []
    for _name, parent, off, ch, c0 in joints:
        vals = data[:, c0:c0 + len(ch)]
        loc = np.broadcast_to(off, (nf, 3)).copy()
        rot_ch = [(c[0], k) for k, c in enumerate(ch) if c.endswith("rotation")]
        for k, c in enumerate(ch):
            if c.endswith("position"):
                loc[:, "XYZ".index(c[0])] = vals[:, k] + (off["XYZ".index(c[0])] if parent >= 0 else 0.0)
        R = _euler("".join(a for a, _ in rot_ch), vals[:, [k for _, k in rot_ch]]) if rot_ch else \
            np.broadcast_to(np.eye(3), (nf, 3, 3))
        if parent < 0:
            glob_R.append(R)
            glob_p.append(loc)
        else:
            glob_p.append(glob_p[parent] + np.einsum("fij,fj->fi", glob_R[parent], loc))
            glob_R.append(glob_R[parent] @ R)
    pos = np.stack(glob_p, axis=1)
    return _finish(pos, [j[0] for j in joints], 1.0 / dt, path.name, units, up_axis)


def load_trial(path, **kw):
    """Load any supported file by extension (.trc, .c3d, .bvh, .npz)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file; check the path")
    ext = path.suffix.lower()
    fn = {".trc": load_trc, ".c3d": load_c3d, ".bvh": load_bvh, ".npz": load_npz}.get(ext)
    if fn is None:
        raise InputError(f"{path.name}: unsupported motion-capture format {ext!r}; "
                         "use .trc, .c3d, .bvh or .npz")
    try:
        return fn(path, **kw)
    except InputError:
        raise
    except (IndexError, KeyError, ValueError, UnicodeDecodeError) as e:
        raise InputError(f"{path.name}: cannot read it as {ext} ({type(e).__name__}: {str(e)[:80]}); "
                         f"re-export the trial") from None


# ----------------------------------------------------------------------------------------------------------
# derived statistics
# ----------------------------------------------------------------------------------------------------------
_PARTS = {
    "pelvis": [r"^(L|R)?\.?(ASIS|ASI|PSI|PSIS)$", r"sacral|sacr", r"^hips?$", r"pelvis|root"],
    "hand": [r"wrist|wr[ab]$", r"^(left|right)hand$", r"^(l|r)\.?fin$", r"hand"],
    "foot": [r"toe(base)?$", r"heel|hee$", r"^(l|r)\.?toe$"],
}


def find_markers(names, part):
    """Indices of the markers of a body part (first matching pattern group wins)."""
    for pat in _PARTS[part]:
        idx = [i for i, n in enumerate(names)
               if re.search(pat, n, re.IGNORECASE) and not n.lower().endswith("_end")]
        if idx:
            return idx
    eg = (['LWRA', 'R.Wrist', 'LeftHand'] if part == 'hand' else ['LTOE', 'R.Heel', 'LeftToeBase']
          if part == 'foot' else ['LASI', 'V.Sacral', 'Hips'])
    raise InputError(f"no {part} markers found (names like {', '.join(list(names)[:6])}, ...); "
                     f"expected e.g. {'/'.join(eg)}")


class PartStats(NamedTuple):
    lateral_offset: float            # m, mean |distance| of the part from the walking line
    height_band: tuple               # (p5, p50, p95) m above the floor
    speed_edges: np.ndarray          # m/s bin edges
    speed_weights: np.ndarray        # share of walking time per speed bin
    swing_weights: np.ndarray        # share of moving time per 45 deg direction bin, relative to walking
    peak_speed: float                # 99th percentile speed, m/s


class BodyStats(NamedTuple):
    walking_speed: float             # m/s, median while walking
    hand: PartStats
    foot: PartStats
    n_frames: int


def _smooth(x, n=5):
    k = np.ones(n) / n
    pad = np.pad(x, [(n // 2, n // 2)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    return np.apply_along_axis(lambda v: np.convolve(v, k, mode="valid"), 0, pad)


def derive_body_model(trial: MocapTrial, min_walk_speed=0.4) -> BodyStats:
    """Walking speed and, per body part, lateral offset, height band, speed and swing-direction histograms.

    5-frame moving average, central differences. Walking frames: pelvis horizontal speed >= min_walk_speed.
    Heights are above the feet's contact level (2nd percentile of the lowest foot marker), which removes
    lab-origin offsets and marker-on-skin heights.
    """
    pos, rate = trial.positions, trial.rate_hz
    pel = _smooth(pos[:, find_markers(trial.names, "pelvis")].mean(axis=1))
    vel = np.gradient(pel, 1.0 / rate, axis=0)
    vh = vel[:, :2]
    sp = np.linalg.norm(vh, axis=1)
    walking = sp >= min_walk_speed
    if walking.sum() < 10:
        raise InputError(f"the trial has no walking (pelvis speed < {min_walk_speed} m/s in all but "
                         f"{int(walking.sum())} frames)")
    foot_z = pos[:, find_markers(trial.names, "foot"), 2].min(axis=1)
    floor = float(np.percentile(foot_z, 2))           # heights are measured from the feet's contact level
    fwd = vh / np.maximum(sp, 1e-9)[:, None]
    left = np.stack([-fwd[:, 1], fwd[:, 0]], axis=1)
    out = {}
    for part, edges in (("hand", HAND_SPEED_EDGES), ("foot", FOOT_SPEED_EDGES)):
        idx = find_markers(trial.names, part)
        p = _smooth(pos[:, idx])                                       # [F, m, 3]
        v = np.gradient(p, 1.0 / rate, axis=0)
        s = np.linalg.norm(v, axis=2)[walking]                         # [Fw, m]
        rel = p[walking, :, :2] - pel[walking, None, :2]
        lat = np.abs(np.einsum("fmi,fi->fm", rel, left[walking]))
        h = p[walking, :, 2] - floor
        vf = np.einsum("fmi,fi->fm", v[walking, :, :2], fwd[walking])
        vl = np.einsum("fmi,fi->fm", v[walking, :, :2], left[walking])
        moving = np.hypot(vf, vl) > 0.2
        ang = np.arctan2(vl, vf)[moving]
        b = np.floor((ang + np.pi / N_SWING_BINS) / (2 * np.pi / N_SWING_BINS)).astype(int) % N_SWING_BINS
        sw = np.bincount(b, minlength=N_SWING_BINS).astype(float)
        hist = np.histogram(np.clip(s.ravel(), 0, edges[-1] - 1e-9), bins=edges)[0].astype(float)
        out[part] = PartStats(float(lat.mean()), tuple(float(x) for x in np.percentile(h, [5, 50, 95])),
                              edges.copy(), hist / hist.sum(), sw / max(sw.sum(), 1.0),
                              float(np.percentile(s, 99)))
    return BodyStats(float(np.median(sp[walking])), out["hand"], out["foot"], int(pos.shape[0]))


def format_stats(st: BodyStats) -> str:
    lines = [f"walking speed {st.walking_speed:.2f} m/s ({st.n_frames} frames)"]
    for name, p in (("hand", st.hand), ("foot", st.foot)):
        lines.append(f"{name}: lateral {p.lateral_offset:.2f} m, height p5/p50/p95 "
                     f"{p.height_band[0]:.2f}/{p.height_band[1]:.2f}/{p.height_band[2]:.2f} m, "
                     f"speed p99 {p.peak_speed:.2f} m/s")
        lines.append("  speed bins " + " ".join(f"{a:.1f}-{b:.1f}:{w:.2f}" for a, b, w in
                                               zip(p.speed_edges[:-1], p.speed_edges[1:], p.speed_weights,
                                                   strict=True)))
        lines.append("  swing vs walking (0,45,..,315 deg) " + " ".join(f"{w:.2f}" for w in p.swing_weights))
    return "\n".join(lines)


def mocap_main(argv=None) -> int:
    """`fallrisk mocap FILE [--units mm|cm|m] [--up x|y|z]`: print the derived distributions."""
    import argparse

    ap = argparse.ArgumentParser(prog="fallrisk mocap", description=mocap_main.__doc__)
    ap.add_argument("file")
    ap.add_argument("--units", default=None)
    ap.add_argument("--up", default=None)
    a = ap.parse_args(argv)
    try:
        _scale_from_units(a.units, "--units")
        if a.up:
            _to_z_up(np.zeros((1, 1, 3)), a.up)
        kw = {}
        if a.units:
            kw["units"] = a.units
        if a.up:
            kw["up_axis"] = a.up
        print(format_stats(derive_body_model(load_trial(a.file, **kw))))
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0

"""Stage 4a, the object search on one support: a height map of the points above it, raised cells grouped
into components, thin objects grown, fragments merged."""
from __future__ import annotations

import math
from functools import partial

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import _cell_stats, _find, rows_lookup, unique_cells


def _local_sigma(xy: np.ndarray, ref_xy: np.ndarray, ref_z: np.ndarray, z0: float, block: float,
                 fallback: float, min_points: int = 8) -> np.ndarray:
    """Robust spread (1.4826 MAD) of the support's own inlier heights ``ref_z`` per ``block`` xy block, at
    each point ``xy`` (blocks without inliers, e.g. under an object, take the nearest measured block)."""
    if len(ref_z) < min_points:
        return np.full(len(xy), fallback)
    q = np.floor(ref_xy / block).astype(np.int64)
    keys, inv, cnt = unique_cells(q, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    d = np.abs(ref_z - z0)
    order = np.lexsort((d, inv))
    st = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    md = d[order][st + (cnt - 1) // 2]
    ok = cnt >= min_points
    if not ok.any():
        return np.full(len(xy), fallback)
    sig = np.maximum(1.4826 * md[ok], 0.5 * fallback)
    cen = (keys[ok] + 0.5) * block
    return sig[cKDTree(cen).query(xy)[1]]


def height_noise(q: np.ndarray, eyes: np.ndarray, noise_k: float) -> np.ndarray:
    """[N] sigma (m) of the heights of the points ``q`` [N, 3] (engine frame, z up) from the depth noise of
    the nearest sensor (``eyes`` [E, 3]): the depth noise ``noise_k`` x range^2 (``geometry.depth_noise``)
    lies along the sight line, so a height carries its vertical share, |dz| / range of it: ``noise_k`` x
    range x |dz|. A floor seen at a grazing angle from 5 m is noisy in depth (3.8 cm) and little in height
    (0.6 cm from 0.8 m up)."""
    d = q[:, None, :] - np.asarray(eyes, float)[None]
    r2 = np.sum(d ** 2, axis=2)
    k = np.argmin(r2, axis=1)
    rows = np.arange(len(q))
    return noise_k * np.sqrt(r2[rows, k]) * np.abs(d[rows, k, 2])


def _height_objects(p: np.ndarray, idx: np.ndarray, z0: float, sigma0: float, ref: np.ndarray,
                    cfg: PerceptionConfig, eyes: np.ndarray | None = None):
    """Objects on one support from a height map of the points ``idx`` above it.

    The noise of a point's height is the measured spread of the support's own points (MAD per block), and
    where the sensors are known (``eyes`` [E, 3], engine frame) at least the depth noise at the point's range
    as it moves a height (``height_noise``): the support's inliers are a height band at most
    ``cfg.peak_band_max`` wide, so far from the sensor, where the noise is wider than the band, their spread
    understates it. A ``cfg.obj_cell`` cell is raised when its median height exceeds the support by more than
    that noise (divided by sqrt(points in the cell)) and at least ``cfg.min_object_height``. A component is
    an object only when its top (90th percentile of its heights) rises above the support by more than
    ``cfg.rise_sigmas`` of those sigmas: a one-sided Gaussian height test (3 sigmas: a false alarm rate of
    0.13%), so that the depth noise of a far floor does not make flat objects. Raised cells are grouped
    8-connected; neighbouring cells join only when their tops (90th percentile) differ by less than
    ``cfg.split_dz`` (touching objects of different heights,
    stacks, split). Returns a list of point-index arrays (one per component, all points of its cells).
    """

    if len(idx) == 0:
        return []
    xy, z = p[idx, :2], p[idx, 2]
    sig = _local_sigma(xy, p[ref, :2], p[ref, 2], z0, cfg.noise_block, sigma0, cfg.noise_block_points)
    model = np.zeros(len(idx))
    if eyes is not None and len(eyes):
        model = height_noise(p[idx], eyes, cfg.noise_k)
        sig = np.maximum(sig, model)
    keys, inv, cnt, med, p90 = _cell_stats(xy, z, cfg.obj_cell)
    sig_c = np.zeros(len(keys))
    np.maximum.at(sig_c, inv, sig)
    thr = np.maximum(cfg.min_object_height, cfg.raise_sigmas * 1.25 * sig_c / np.sqrt(cnt))
    raised = (med - z0 > thr) & (cnt >= cfg.raise_min_points)
    tall = np.maximum(cfg.raise_tall, cfg.raise_tall_sigmas * sig_c)
    raised |= (p90 - z0 > tall) & (cnt >= cfg.raise_tall_points)
    if not raised.any():
        return []
    rk = keys[raised]
    top = p90[raised]
    k0 = rk.min(axis=0)
    g = rk - k0
    img = -np.ones(tuple(g.max(axis=0) + 1), np.int64)
    img[g[:, 0], g[:, 1]] = np.arange(len(rk))
    rows, cols = [], []
    near = ((1, 0), (0, 1), (1, 1), (1, -1))
    gap = ((2, 0), (0, 2), (2, 1), (1, 2), (2, -1), (1, -2), (2, 2), (2, -2))
    for dx, dy in near + gap:
        nb = g + np.array([dx, dy])
        ok = (nb[:, 0] >= 0) & (nb[:, 1] >= 0) & (nb[:, 0] < img.shape[0]) & (nb[:, 1] < img.shape[1])
        j = np.full(len(g), -1)
        j[ok] = img[nb[ok, 0], nb[ok, 1]]
        ok = j >= 0
        i = np.flatnonzero(ok)
        j = j[ok]
        dz = np.abs(top[i] - top[j])
        tol = np.maximum(cfg.split_dz, cfg.split_rel * (np.minimum(top[i], top[j]) - z0))
        keep = dz < tol
        if (dx, dy) in gap:  # across one unseen cell (a sparsely seen object): only at the same top height,
            # and not where the support itself is seen between them (two objects side by side)
            mid = rk[i] + np.array([dx // 2, dy // 2])
            seen_mid = rows_lookup(mid, keys) >= 0
            keep = (dz < cfg.gap_dz_share * cfg.split_dz) & ~seen_mid
        rows.append(i[keep])
        cols.append(j[keep])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    gm = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(rk), len(rk)))
    ncomp, comp = connected_components(gm, directed=False)
    cell_comp = -np.ones(len(keys), np.int64)
    cell_comp[np.flatnonzero(raised)] = comp
    _grow_thin(keys, med - z0, thr, cell_comp, ncomp, cfg.grow_rings, p90 - z0, cfg.thin_height,
               cfg.grow_min_height, cfg.grow_slack)
    pc = cell_comp[inv]
    out = []
    order = np.argsort(pc, kind="stable")
    splits = np.flatnonzero(np.diff(pc[order])) + 1
    for members in np.split(order, splits):
        if len(members) == 0 or pc[members[0]] < 0:
            continue
        c = idx[members]
        q = p[c]
        ext = np.ptp(q[:, :2], axis=0).max()
        hgt = q[:, 2].max() - z0
        if len(c) < cfg.min_object_points or ext < cfg.min_object_extent:
            continue
        # significance: the mean height above the support against the support's noise (sigma / sqrt(n))
        s_m = float(np.median(sig[members]))
        if (q[:, 2].mean() - z0) * math.sqrt(len(c)) < cfg.object_significance * s_m or \
                hgt < cfg.min_top_heights * cfg.min_object_height:
            continue
        if float(np.percentile(q[:, 2], 90)) - z0 <= cfg.rise_sigmas * float(np.median(model[members])):
            continue  # within the depth noise at its range: the support's noise
        # points at the support's own height in the border cells belong to the support (not for thin objects,
        # whose points reach down into the support's noise band); a component reaching high with too few
        # points above that band is the support's noise and a few stray points (depth noise scatters a
        # neighbour's points along the rays over the support), not an object
        low = q[:, 2] - z0 < np.maximum(cfg.min_object_height, cfg.support_band_sigmas * sig[members])
        if hgt > cfg.tall_bands * max(cfg.min_object_height, cfg.support_band_sigmas * s_m):
            if (~low).sum() < cfg.min_object_points:
                continue
            c = c[~low]
        out.append(c)
    # merge a component into a touching taller one when it is tiny (edge fragments of one object)
    return out


def _grow_thin(keys: np.ndarray, h: np.ndarray, thr: np.ndarray, cell_comp: np.ndarray, ncomp: int,
               rings: int, top: np.ndarray, thin: float = 0.06, min_h: float = 0.004,
               slack: float = 0.01) -> None:
    """Grow the components (``cell_comp`` >= 0, in place) into neighbouring unraised cells whose median height
    ``h`` above the support is nearer the component's level than the support's: a thin object (plate, book,
    laptop) is sparsely seen and noisy, and its border cells or cells with one point miss the noise threshold
    ``thr``; only components whose mean cell height is under ``thin`` (and top ``top``, per cell, under twice
    that) grow (taller objects have all their cells
    raised already, and a grown backrest would swallow what stands beside it)."""
    if ncomp == 0 or rings <= 0:
        return
    m = cell_comp >= 0
    lvl = np.zeros(ncomp)
    cnt = np.bincount(cell_comp[m], minlength=ncomp)
    np.add.at(lvl, cell_comp[m], h[m])
    lvl = lvl / np.maximum(cnt, 1)
    hi = np.zeros(ncomp)
    np.maximum.at(hi, cell_comp[m], top[m])
    lvl = np.where(hi < 2.0 * thin, lvl, np.inf)  # anything reaching higher is not thin
    k0 = keys.min(axis=0)
    g = keys - k0
    img = -np.ones(tuple(g.max(axis=0) + 3), np.int64)  # one cell of padding on each side
    img[g[:, 0] + 1, g[:, 1] + 1] = np.arange(len(keys))
    nb8 = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
    for _ in range(rings):
        free = np.flatnonzero(cell_comp < 0)
        if len(free) == 0:
            break
        gf = g[free] + 1
        prop = -np.ones(len(free), np.int64)
        for dx, dy in nb8:
            j = img[gf[:, 0] + dx, gf[:, 1] + dy]
            lab = np.where(j >= 0, cell_comp[np.maximum(j, 0)], -1)
            prop = np.where((prop < 0) & (lab >= 0), lab, prop)
        ok = prop >= 0
        hf, lv = h[free[ok]], lvl[prop[ok]]
        ok[ok] = (hf > np.minimum(0.5 * lv, thr[free[ok]])) & (hf > min_h) & (hf < 1.5 * lv + slack) & \
            (lv < thin)
        if not ok.any():
            break
        cell_comp[free[ok]] = prop[ok]
    # thin components that now touch at the same level are one object (a noisy book or plate seen in pieces)
    parent = np.arange(ncomp)
    find = partial(_find, parent)

    a_idx = np.flatnonzero(cell_comp >= 0)
    ga = g[a_idx] + 1
    for dx, dy in nb8[:1] + nb8[2:3] + nb8[4:6]:
        j = img[ga[:, 0] + dx, ga[:, 1] + dy]
        ok = j >= 0
        la, lb = cell_comp[a_idx[ok]], cell_comp[np.maximum(j[ok], 0)]
        sel = (lb >= 0) & (la != lb)
        for x, y in set(zip(la[sel].tolist(), lb[sel].tolist(), strict=True)):
            if lvl[x] < thin and lvl[y] < thin and abs(lvl[x] - lvl[y]) < 0.5 * max(lvl[x], lvl[y]):
                parent[find(x)] = find(y)
    roots = np.array([find(i) for i in range(ncomp)])
    m = cell_comp >= 0
    cell_comp[m] = roots[cell_comp[m]]


def _merge_fragments(p: np.ndarray, comps: list, z0: float, cfg: PerceptionConfig) -> list:
    """Join components whose points touch in 3-D (closer than ``cfg.fragment_gap``) when their tops agree
    (within ``cfg.split_dz`` or a third of the lower one's height) and the union stays object-sized: a
    sparsely seen object falls apart in the height map where noise leaves its cells empty or uneven.

    A top is the 95th percentile of a component's heights, or its highest point: a fragment of few points (a
    sliver of a face seen from the side, sparse at range) has its 95th percentile well under the face's top
    edge, which its highest points still share with the rest of the face (within ``cfg.split_dz``)."""
    if len(comps) < 2:
        return comps
    lab = np.concatenate([np.full(len(c), i) for i, c in enumerate(comps)])
    pts = p[np.concatenate(comps)]
    pairs = cKDTree(pts).query_pairs(cfg.fragment_gap, output_type="ndarray")
    if len(pairs) == 0:
        return comps
    a, b = lab[pairs[:, 0]], lab[pairs[:, 1]]
    d = a != b
    cand = unique_cells(np.stack([np.minimum(a[d], b[d]), np.maximum(a[d], b[d])], axis=1))  # sorted pairs
    top = [float(np.percentile(p[c, 2], 95)) - z0 for c in comps]
    peak = [float(p[c, 2].max()) - z0 for c in comps]
    parent = list(range(len(comps)))
    find = partial(_find, parent)

    members = {i: [i] for i in range(len(comps))}
    for x, y in cand.tolist():
        rx, ry = find(x), find(y)
        if rx == ry:
            continue
        if abs(top[x] - top[y]) > max(cfg.split_dz, cfg.split_rel * min(top[x], top[y])) and \
                abs(peak[x] - peak[y]) > cfg.split_dz:
            continue
        xy = p[np.concatenate([comps[k] for k in members[rx] + members[ry]]), :2]
        if np.ptp(xy, axis=0).max() > cfg.max_fragment_union:
            continue
        parent[rx] = ry
        members[ry] += members.pop(rx)
    return [np.concatenate([comps[k] for k in ms]) for ms in members.values()]

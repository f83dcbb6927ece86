"""``PerceptionConfig``: the settings of every perception stage (host only, no heavy imports)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PerceptionConfig:
    voxel: float = 0.01  # m, processing resolution (downsample first)
    normal_voxel: float = 0.03  # m, normals (and gravity) are computed on this coarser grid
    normal_radius: float = 0.1  # m
    normal_nn: int = 30
    noise_k: float = 0.0015  # depth noise sigma = noise_k * range^2 (m) when the sensor position is known
    up_cone_deg: float = 50.0  # how far gravity may be from the frame's prior up (camera pitch 30-40 deg)
    horizontal_deg: float = 15.0  # a point's normal within this of up: an upward-facing point
    plane_tol: float = 0.012  # m, half-thickness of a support's inlier band
    grid: float = 0.03  # m, xy grid of horizontal regions
    min_support_area: float = 0.08  # m^2 (small side tables, chair seats, shelf boards)
    min_support_extent: float = 0.3  # m, longest side of a support's box
    min_support_height: float = 0.05  # m above the floor (a shelf's bottom board)
    obj_cell: float = 0.02  # m, height-map cell of the object search on a support
    min_object_height: float = 0.008  # m, a raised cell is at least this far above its support
    split_dz: float = 0.03  # m, neighbouring raised cells whose tops differ more belong to different objects
    support_margin: float = 0.04  # m, objects may overhang a support's outline by this much
    grow_rings: int = 2  # cells a thin object's footprint may grow past its raised cells (_grow_thin)
    min_height_seen_from_below: float = 0.035  # m, on a board every sensor saw from below (its top unseen)
    max_object_range: float = 6.0  # m from the nearest sensor; farther clusters are not assessed (depth noise)
    fragment_gap: float = 0.025  # m, height-map components closer than this in 3-D may be one object ...
    max_fragment_union: float = 0.3  # m, ... when the union is no wider than this
    support_search: float = 0.12  # m, objects hiding a support's edge may reach this far past its seen outline
    max_headroom: float = 2.5  # m
    min_floor_area: float = 0.3  # m^2
    floor_visible_area: float = 1.5  # m^2: a smaller lowest surface triggers the "no floor visible" warning
    cluster_radius: float = 0.022  # m, Euclidean clustering
    min_object_points: int = 15  # downsampled points
    min_object_extent: float = 0.04  # m, a smaller footprint is noise or a leg
    min_side_coverage: float = 0.15  # share of its side-view bounding box an object's points cover (_sparse)
    object_clearance: float = 0.004  # m above the support band
    max_object_extent: float = 0.65  # m, a larger cluster is furniture
    max_floor_object_height: float = 0.65  # m
    min_unseen_support_height: float = 0.3  # m: a cluster this high with nothing seen below it rests on a hidden top
    column: float = 0.005  # m, completion column size
    # balls (_ball): a cluster whose points fit a sphere resting on its support is completed as that sphere. On
    # the real scans the TUM globe is the one ball (fit RMS 0.059 r, seen height 1.01 x 2r, seen width 0.86 x 2r,
    # coverage 0.69); the clusters with ball-like extents (cups, boxes, vases, bottles) fit with RMS >= 0.145 r,
    # and the tall thin ones that fit better (bottles, posts: RMS 0.025-0.072 r) are at most 0.48 x 2r wide
    ball_rms: float = 0.08  # the fit's RMS residual is at most this share of r ...
    ball_rms_noise: float = 2.5  # ... and at most this many depth-noise sigmas at the cluster's range ...
    ball_rms_floor: float = 0.005  # m, ... plus this (half a voxel: centroids and surface texture)
    ball_height: tuple = (0.85, 1.15)  # the seen top's height above the support, as a share of 2r
    ball_width: tuple = (0.7, 1.15)  # the seen extent across the view, as a share of 2r (a neighbour may hide
    #                                  a side: the globe's is 0.86; more than 1 is something wider than a ball)
    ball_coverage: float = 0.85  # the unit directions from the centre to the points average to at most this
    #                              length: not a flat patch (a cap of 46 deg half-angle; a hemisphere seen from
    #                              its pole, foreshortened, is 0.67)
    ball_cd: float = 0.47  # drag coefficient of a sphere
    max_support_vertices: int = 16
    density: float = 700.0
    friction: float = 0.6
    cd: float = 1.05
    up_hint: tuple | None = None  # force the up direction (input frame), e.g. (0, 0, 1)

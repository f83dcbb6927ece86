"""``PerceptionConfig``: the settings of every perception stage (host only, no heavy imports).

The ``[perception]`` section of the run config (``fallrisk_jax.config``; TOML ``[perception]``, ``--set
perception.key=value``). Lengths in metres, areas in m^2, angles in degrees, counts of downsampled points
unless a field says otherwise. Scanned objects' and the floor's material: the config's ``[material]``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from fallrisk_jax.errors import InputError

# fields that must be > 0 (sizes of grids and cells, radii, counts); the others must be finite and >= 0
_POSITIVE = ("voxel", "normal_voxel", "normal_radius", "normal_nn", "grid", "obj_cell", "cluster_radius",
             "min_object_points", "column", "max_support_vertices", "seen_step", "rest_bin",
             "stab_directions", "cyl_min_points")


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
    # m from the nearest sensor; farther clusters are not assessed (depth noise)
    max_object_range: float = 6.0
    fragment_gap: float = 0.025  # m, height-map components closer than this in 3-D may be one object ...
    max_fragment_union: float = 0.3  # m, ... when the union is no wider than this
    # m, objects hiding a support's edge may reach this far past its seen outline
    support_search: float = 0.12
    max_headroom: float = 2.5  # m
    min_floor_area: float = 0.3  # m^2
    floor_visible_area: float = 1.5  # m^2: a smaller lowest surface is the floor only by its structure ...
    floor_eye_min: float = 0.2  # m, ... (gravity._floor_by_structure): a known sensor above it from this ...
    floor_eye_max: float = 3.0  # m, ... to this (heights a sensor is carried at: a robot's base to overhead)
    #                              and furniture standing on it (a structure from it up to a support); else
    #                              the "no floor visible" warning
    cluster_radius: float = 0.022  # m, Euclidean clustering
    min_object_points: int = 15  # downsampled points
    min_object_extent: float = 0.04  # m, a smaller footprint is noise or a leg
    min_side_coverage: float = 0.15  # share of its side-view bounding box an object's points cover (_sparse)
    max_object_extent: float = 0.65  # m, a larger cluster is furniture
    max_floor_object_height: float = 0.65  # m
    # m: a cluster this high with nothing seen below it rests on a hidden top
    min_unseen_support_height: float = 0.3
    column: float = 0.005  # m, completion column size
    # balls (_ball): a cluster whose points fit a sphere resting on its support is completed as that sphere.
    # On the real scans the TUM globe is the one ball (fit RMS 0.059 r, seen height 1.01 x 2r, seen width
    # 0.86 x 2r, coverage 0.69); the clusters with ball-like extents (cups, boxes, vases, bottles) fit with
    # RMS >= 0.145 r, and the tall thin ones that fit better (bottles, posts: RMS 0.025-0.072 r) are at most
    # 0.48 x 2r wide
    ball_rms: float = 0.08  # the fit's RMS residual is at most this share of r ...
    ball_rms_noise: float = 2.5  # ... and at most this many depth-noise sigmas at the cluster's range ...
    ball_rms_floor: float = 0.005  # m, ... plus this (half a voxel: centroids and surface texture)
    ball_height_min: float = 0.85  # the seen top's height over the support, as a share of 2r: at least ...
    ball_height_max: float = 1.15  # ... and at most this
    ball_width_min: float = 0.7  # the seen extent across the view, as a share of 2r (a neighbour may hide
    #                                a side: the globe's is 0.86; more than 1 is something wider than a ball)
    ball_width_max: float = 1.15
    ball_coverage: float = 0.85  # the unit directions from the centre to the points average to at most this
    #                              length: not a flat patch (a cap of 46 deg half-angle; a hemisphere seen
    #                              from its pole, foreshortened, is 0.67)
    ball_cd: float = 0.47  # drag coefficient of a sphere
    max_support_vertices: int = 16
    # gravity and floor (gravity.py)
    up_min_normals: int = 50  # fewer upward-facing normals: "no horizontal surface found"
    up_samples: int = 20000  # normals sampled for the up vote ...
    up_seeds: int = 1500  # ... and candidate directions among them
    up_vote_deg: float = 8.0  # deg, a normal within this of a candidate votes for it
    up_refine_deg: float = 4.0  # deg, the winner: re-averaged over the normals within up_vote_deg, then this
    up_min_votes: int = 30  # fewer votes for the winner (or under up_min_vote_share of them): no surface
    up_min_vote_share: float = 0.02
    up_hist_bin: float = 0.01  # m, height bins of upward-facing points (where the floor is, no prior)
    floor_refit_deg: float = 0.3  # deg, a floor plane fit this far from the normals' up: a second pass
    floor_band_sigmas: float = 3.0  # the floor height: re-centred on points within this many sigmas ...
    floor_band_min: float = 0.01  # m, ... but at least this ...
    floor_band_max: float = 0.06  # m, ... and at most this
    below_floor_depth: float = 0.05  # m, points this far under the floor ...
    max_below_floor_share: float = 0.03  # ... more than this share of them: it is not the floor (a warning)
    # horizontal regions (supports.py)
    # seen from above or below (supports.view_side): a region is seen from above when this share of its points
    # have normals that, oriented toward a known sensor, face up (a sensor above them) ...
    seen_above_share: float = 0.5
    # ... else it is a ceiling or an underside, a support (a board's unseen top) only when something is seen
    # resting on it: points higher than its band and this many depth-noise sigmas (4: a one-sided Gaussian
    # false alarm of 3e-5 per point) ...
    rest_noise_sigmas: float = 4.0
    past_edge_share: float = 0.5  # ... with this share seen past its edge (the sight line from a sensor below
    #                               meets its plane outside its outline: not through a ceiling's recess)
    ceiling_height: float = 2.3  # m, no sensor known: a region this high with nothing resting on it is a
    #                              ceiling (a tall wardrobe's top is 2.0-2.2 m, a room's ceiling 2.4 m up)
    height_bin: float = 0.005  # m, bins of the height histogram of upward-facing points
    max_height_peaks: int = 60  # at most this many histogram peaks are taken as surfaces
    min_peak_count: float = 4.0  # a smoothed histogram peak under this many points ends the search
    min_region_points: int = 40  # points of a surface's xy region (and the fewest left to search)
    min_band_points: int = 10  # points in a peak's height band
    peak_band_init: float = 0.02  # m, first half-width of a peak's height band ...
    peak_band_sigmas: float = 3.0  # ... then this many robust sigmas of its heights ...
    peak_band_min: float = 0.008  # m, ... clipped to [peak_band_min, peak_band_max]
    peak_band_max: float = 0.035  # m
    min_surface_sigma: float = 0.002  # m, floor of a surface's measured height spread
    surface_noise_factor: float = 1.5  # where the sensors are known, a surface's height spread is at most
    #   this many depth-noise sigmas at its range (noise_k range^2, with the voxel's quantisation): what is
    #   spread wider is something thin lying on it (a book flat on a board), not the board's noise; 0: off
    merge_dz: float = 0.035  # m, a region over a larger one within max(this, merge_sigmas sigma) ...
    merge_sigmas: float = 4.0
    merge_margin: float = 0.03  # m, ... with over merge_inside_share of it in the larger one's hull grown by
    merge_inside_share: float = 0.5  # this, is the same surface
    layer_cell_points: int = 4  # lower layer (_lower_layer): cells with this many points have a median height
    layer_min_cells: int = 6  # cells of each layer
    layer_min_sep: float = 0.012  # m, the layers' medians at least this far apart ...
    layer_sep_spreads: float = 4.0  # ... and more than this many times the larger layer's spread
    layer_min_points: int = 10  # points of the lower layer
    board_gap: float = 0.08  # m, a board this much higher (overlapping in xy) is the board above
    board_overlap_margin: float = 0.02  # m, boards overlap when one's outline grown by this reaches the other
    board_thickness: float = 0.06  # m, the search under a board above stops this far under it
    stack_dz: float = 0.03  # m, an object whose base is this close to another's top rests on it (stacks.py)
    # what a segment rests on (resting.py): an empty height gap in a segment over its support ...
    rest_gap: float = 0.03  # m, ... at least this tall ...
    rest_bin: float = 0.01  # m, ... in height bins of this ...
    rest_gap_points: int = 1  # ... holding at most this many points (depth noise) each: its upper part does
    #                           not touch the support and rests on a board the scan does not show
    rest_board_tol: float = 0.025  # m, upper parts over one board with bases this close share a hidden board
    rest_board_band: float = 0.015  # m, the hidden board's edge: points this close to the upper part's base
    # grouping by stability (stability.py): a segment's contact with its support is its points within ...
    stab_contact_height: float = 0.02  # m, ... this height above the support; with fewer than ...
    stab_contact_points: int = 5  # ... this many of them it does not touch its support
    # m, it stands alone when its centre of mass is this far inside its contact footprint in every one of
    # stab_directions directions (0: touching its support is enough, so only floating segments merge and a
    # split's parts need only touch it). Measured (scripts/bench_segmentation.py): 0.01 gives dev 0.823 /
    # 0.846 and mOSD learn 0.872 / 0.895 (recall / precision), 0 gives 0.823 / 0.840 and 0.872 / 0.810 (it
    # splits real cylinders at the neck of their seen outline); the stage off: 0.816 / 0.839, 0.872 / 0.872
    stab_min_margin: float = 0.01
    stab_directions: int = 16  # horizontal directions of that test (engine.physics.directions)
    stab_touch: float = 0.02  # m, segments with points this close lean on each other (merge candidates)
    stab_neck_share: float = 0.5  # a slab across a segment this share as wide as its narrower side: a neck
    #                              where it may be split (0: no splitting) ...
    stab_union_fill: float = 0.75  # ... when its footprint fills under this share of its smallest rectangle
    #                               and both parts stand alone
    # an upward face inside a segment, below its top (stability.split_nonconvex): a flat level of its obj_cell
    # cell tops (cells of raise_tall_points or more), split_dz or more under the rest, of at least
    # split_min_cells cells holding half their points within split_face_spread of their top, its tops' robust
    # spread at most split_face_spread: a convex object lies under each of its faces, so the segment is two
    # objects, side by side or stacked (the upper part: its points 2 split_face_spread over the face), when
    # the parts stand; a face with split_cavity_share of its points inside the higher part's outline is a
    # cavity (a pot's inside bottom), not a top
    split_min_cells: int = 6
    split_face_spread: float = 0.006  # m
    split_cavity_share: float = 0.5
    split_depth: int = 2  # the parts are split again this many times at most (three boxes stacked; 0: off)
    # pieces of one occluded object (occlusion.py): two segments on a support at most occl_max_gap apart (m;
    # 0: off) whose gap every sensor's sight line finds hidden (at least occl_shadow_share of it by something
    # else than the two: a nearer segment), with at most occl_hull_points other points inside the convex
    # hull of their points (one convex solid), are one object
    occl_max_gap: float = 0.1  # m
    occl_shadow_share: float = 0.5
    occl_hull_points: int = 3
    # object search on a support (heightmap.py)
    noise_block: float = 0.15  # m, xy blocks of the support's noise map (robust spread of its heights) ...
    noise_block_points: int = 8  # ... measured where a block holds this many of its points
    raise_sigmas: float = 3.0  # a cell is raised: its median this many noise sigmas up (>= min_object_height)
    raise_min_points: int = 2  # ... holding this many points
    raise_tall: float = 0.05  # m, or its 90th percentile above max(this, raise_tall_sigmas sigma) ...
    raise_tall_sigmas: float = 4.0
    raise_tall_points: int = 3  # ... holding this many points
    split_rel: float = 0.35  # neighbouring tops may also differ by this share of the lower one's height
    gap_dz_share: float = 0.5  # across an unseen cell, tops within this share of split_dz join
    rise_sigmas: float = 3.0  # an object's top (90th percentile) rises this many height sigmas of the depth
    #                           noise at its range (heightmap.height_noise) above its support (one-sided
    #                           Gaussian test, false alarm 0.13%)
    object_significance: float = 8.0  # mean height x sqrt(points) at least this many noise sigmas
    min_top_heights: float = 1.5  # the top at least this many min_object_height above the support
    support_band_sigmas: float = 2.0  # points within max(min_object_height, this many sigmas): the support's
    tall_bands: float = 4.0  # a component taller than this many of those bands drops its support points
    thin_height: float = 0.06  # m, components under this mean height are thin (they grow, _grow_thin)
    grow_min_height: float = 0.004  # m, a cell a thin object grows into is at least this high ...
    grow_slack: float = 0.01  # m, ... and under 1.5 x its level + this
    # furniture or object (furniture.py, segment.py)
    band_sigmas: float = 3.0  # a support's band half-width: max(plane_tol, this many of its height sigmas)
    rim_width: float = 0.03  # m, points this close to a support's outline are on its rim
    rim_min_share: float = 0.2  # a long component with this share on the rim runs along it (_split_rim)
    piece_factor: int = 4  # a piece in its own right has this many times min_object_points
    wall_gap: float = 0.012  # m, a wall cell has points this far past the board's band (below and above) ...
    wall_reach: float = 0.06  # m, ... up to this far
    wall_min_length: float = 0.15  # m, a line of wall cells this long is a panel ...
    wall_top_gap: float = 0.05  # m, ... reaching this close to the board above
    high_rim_gap: float = 0.02  # m, a rim cell reaching this close to the board above is a back or side panel
    below_depth: float = 0.2  # m, a structure passing a board: points down to this far under it ...
    below_gap: float = 0.015  # m, ... from this far under its band ...
    below_floor_clearance: float = 0.03  # m, ... not lower than this above the floor
    panel_thickness: float = 0.07  # m, a panel: thinner than this, wider than panel_width, taller than
    panel_width: float = 0.25  # m
    panel_height: float = 0.2  # m, panel_height
    # a panel seen through depth noise (sensors known): its robust thickness (5-95 percentile across it) may
    # be this many depth-noise sigmas (noise_k range^2 at its range) over panel_thickness; a point this many
    # sigmas from a found panel's plane lies on it (furniture.on_panel)
    panel_noise_sigmas: float = 4.0
    panel_member_share: float = 0.8  # a component in a shelf with this share of its points on a panel's plane
    panel_reach: float = 0.1  # m, ... along the panel's seen length continued by this, is part of that panel
    backrest_aspect: float = 0.25  # a backrest: thinner than this share of its width, wider and taller than
    backrest_width: float = 0.3  # m
    backrest_height: float = 0.3  # m
    blocked_min_edge: float = 0.1  # m, a support edge this long is blocked by panel points within ...
    blocked_dist: float = 0.06  # m, this of it ...
    blocked_bin: float = 0.02  # m, ... along more than blocked_cover of it (in bins of this)
    blocked_cover: float = 0.5
    lift_touch: float = 0.05  # m, _lift_onto_boards: a board's region reaches this far across it ...
    lift_min_rise: float = 0.15  # m, ... boards this much above the component's support ...
    lift_foot_band: float = 0.05  # m, ... its lowest points above the board within this of the band
    hidden_top_min_width: float = 0.05  # m, on a hidden top (_resting_shape): this wide both ways ...
    hidden_top_max_height: float = 0.35  # m, ... at most this tall ...
    hidden_top_face_band: float = 0.02  # m, ... hidden_top_face_share of its points this close to its top
    hidden_top_face_share: float = 0.3
    hidden_top_below_share: float = 0.1  # ... and points below in under this share of its cells
    hidden_top_pad: float = 0.06  # m, a hidden top is the object's footprint rectangle grown by this
    structure_cell: float = 0.03  # m, structures above the floor: cells of this ...
    structure_gap: float = 0.045  # m, ... joined across gaps under this
    # a support its objects hide (covered.py): a patch of upward-facing points too small for a support, on a
    # structure standing on the floor, with something resting on it, is a support as large as the
    # structure's cells from this far under it up to its band (the furniture's extent at that height; 0: off)
    covered_slab: float = 0.06  # m
    covered_base_band: float = 0.05  # m, what rests on it has its lowest points this close over its band
    covered_depth: float = 0.2  # m, the structure reaches the floor or this far under the patch (foot hidden)
    furniture_overlap: float = 0.05  # m, supports overlapping by this in xy are one piece of furniture
    colour_min_chroma: float = 0.06  # flat objects by colour: chromaticity this far off the support's hue ...
    colour_min_area: float = 0.01  # m^2, ... a footprint of at least this ...
    colour_min_fill: float = 0.5  # ... filling this share of its rectangle
    big_share: float = 0.5  # a component covering this share of its support is furniture ...
    big_extent: float = 0.45  # m, ... as is one this wide reaching within big_top_gap of the board above
    big_top_gap: float = 0.03  # m
    wallpiece_top_gap: float = 0.04  # m, a wall piece reaches this close to the board above ...
    wallpiece_hug: float = 0.6  # ... with this share on the rim, or under wallpiece_inside inside the outline
    wallpiece_inside: float = 0.5
    edge_height: float = 0.03  # m, a board's front edge: under this high with edge_hug of it on the rim
    edge_hug: float = 0.7
    through_gap: float = 0.015  # m, in a shelf, structure passing the board below its band + this ...
    through_share: float = 0.5  # ... under this share of the cells: furniture
    inside_share: float = 0.4  # a component with less inside the support is judged as outside it ...
    near_share: float = 0.05  # ... rejected when under this share is near the support ...
    outside_below_share: float = 0.25  # ... or structure continues below this share of it ...
    over_below_share: float = 0.75  # ... unless it is over an open top: structure below under this share ...
    over_hug: float = 0.3  # ... and under this share on the rim
    tall_structure_rise: float = 0.15  # m, on the floor: part of a structure reaching this much higher ...
    tall_structure_extent: float = 0.45  # m, ... or this wide and ...
    tall_structure_share: float = 0.5  # ... the component under this share of its width: furniture
    under_narrow: float = 0.15  # m, on the floor under a support: narrower than this ...
    under_reach_narrow: float = 0.3  # m, ... reaching within this under the support (else under_reach) ...
    under_reach: float = 0.2  # m
    under_margin: float = 0.03  # m, ... with under_share of it in the support's outline shrunk by this: a leg
    under_share: float = 0.2
    leg_top_tol: float = 0.05  # m, on the floor, narrower than under_narrow, its top this close to a
    #                            support's height and within support_search of its outline: a leg carrying it
    leg_share: float = 0.5  # ... (this share of its points within support_search of the outline)
    # completion (complete.py)
    top_radius: float = 0.02  # m, a column's top is the highest point within this
    # percent: an object's footprint is the hull of its points within this percentile of either end of their
    # smallest rectangle's axes (the depth noise's tails trimmed: complete.trim_footprint; 0: all points)
    foot_trim_pct: float = 0.0  # 0: off (2 on dev: scan Spearman .730 -> .739, a partly hidden book lost)
    view_clearance: float = 0.04  # m, the sight line stops this far (plus half its width) short of an object
    view_min_gap: float = 0.05  # m, ... checked for blocking points when longer than this ...
    view_start: float = 0.3  # m, ... from this far from the sensor ...
    view_step: float = 0.015  # m, ... in steps of this ...
    view_block_radius: float = 0.012  # m, ... a scan point within this blocks the view
    top_seen_margin: float = 0.01  # m, a sensor this far above an object's top saw its top face
    # coverage (coverage.py): the share of an object's completed surface that the scan saw
    seen_radius: float = 0.02  # m, a surface sample this close to one of the object's points was seen
    seen_step: float = 0.01  # m, spacing of the surface samples
    cd: float = 1.05  # drag coefficient of a scanned object completed as a box
    # upright cylinders (shapes.cylinder): a circle fitted to the xy of an object's side points (over its base
    # and under its top by cyl_top_gap, and 2 depth-noise sigmas under the top) ...
    cyl_top_gap: float = 0.01  # m
    cyl_min_points: int = 30  # ... at least this many of them (downsampled points) ...
    cyl_fit_rounds: int = 2  # ... refitted this many times to those within 2.5 robust sigmas of it ...
    cyl_min_arc_deg: float = 90.0  # deg, ... covering at least this much of the circle ...
    cyl_max_layer: float = 0.5  # ... at most this share of them in one flat slab (shapes.layer_share) ...
    #                               and fitting them no worse than a rectangle: an upright cylinder
    cyl_cd: float = 0.9  # drag coefficient of an upright cylinder (a finite one, across its axis)
    up_hint: str = "auto"  # the up direction (input frame): "auto" (estimate it) or "x,y,z", e.g. "0,0,1"

    def __post_init__(self):
        """``InputError`` for a value no stage can use (one line naming the key)."""
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, str):
                continue
            if not math.isfinite(v) or v < 0 or (f.name in _POSITIVE and v <= 0):
                need = "> 0" if f.name in _POSITIVE else "finite and >= 0"
                raise InputError(f"perception.{f.name} must be {need}, got {v!r}")
        for lo, hi in (("ball_height_min", "ball_height_max"), ("ball_width_min", "ball_width_max")):
            if getattr(self, lo) > getattr(self, hi):
                raise InputError(f"perception.{lo} must be <= perception.{hi}, got {getattr(self, lo)} > "
                                 f"{getattr(self, hi)}")
        self.up_vector()

    def up_vector(self) -> tuple | None:
        """``up_hint`` as a unit (x, y, z), or None for "auto"."""
        if self.up_hint.strip().lower() == "auto":
            return None
        try:
            u = [float(x) for x in self.up_hint.split(",")]
        except ValueError:
            u = []
        n = math.sqrt(sum(x * x for x in u))
        if len(u) != 3 or not math.isfinite(n) or n == 0:
            raise InputError(f"perception.up_hint must be auto or three numbers x,y,z, not all 0 (0,0,1), "
                             f"got {self.up_hint!r}")
        return tuple(x / n for x in u)

"""The segmenter's parameters, with their units; they travel in the model file's metadata as JSON."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SegmenterParams:
    """Every parameter of :func:`service.segmentation.segment_frame`.

    Lengths in metres, angles in degrees, sizes in full-resolution pixels unless the name says patches.
    A depth-dependent threshold ``a + b z^2`` is in metres with ``z`` the camera-frame depth in metres.
    """

    #: Side of the square surface patches the segmenter works on, pixels (the frame is cut into a grid).
    patch_px: int = 4
    #: A patch needs at least this share of its pixels with a depth reading to take part.
    min_patch_valid_fraction: float = 0.5
    #: Depth jump between neighbouring patches (and within one) that separates surfaces: a + b z^2 metres.
    depth_jump_a_m: float = 0.015
    depth_jump_b_per_m: float = 0.03
    #: ... and so does a step between neighbours out of line with the steps on both sides by a + b z^2 metres.
    depth_step_a_m: float = 0.008
    depth_step_b_per_m: float = 0.01
    #: Normals: PCL-style average 3D gradient over this many patches square (odd).
    normal_window_patches: int = 3

    #: Support planes: at most this many, each found by RANSAC over patches with normals.
    max_planes: int = 5
    #: RANSAC hypotheses per plane (one patch each: its centroid and normal) and its random seed.
    ransac_hypotheses: int = 48
    ransac_seed: int = 0
    #: A patch lies on a plane within a + b z^2 metres of it and with its normal within this angle.
    plane_distance_a_m: float = 0.01
    plane_distance_b_per_m: float = 0.006
    plane_angle_deg: float = 30.0
    #: An object's pixel whose point lies within this factor times that distance of a support plane (not a table
    #: top) is support: the floor that a patch across an object's foot takes with it (0 = off).
    pixel_plane_distance_factor: float = 0.2
    #: The largest plane needs this share of the valid patches; each further plane the second share and
    #: ``outline_piece_fraction`` of its patches in connected pieces that reach the frame's outline (a wall that
    #: furniture in front breaks into pieces, not a box top in mid-frame).
    min_plane_fraction: float = 0.1
    min_extra_plane_fraction: float = 0.05
    outline_piece_fraction: float = 0.3
    #: The ground (the first plane, what objects stand on and heights are measured from) is the lowest of the
    #: planes whose normal, towards the camera, points up in the image by at least this much (-n_y; camera y down):
    #: the camera may be tilted and at any height but not rolled over, and a wall facing it points along the view,
    #: not up. Without such a plane (or at 0) the ground is the largest plane.
    ground_min_up: float = 0.3
    #: The first plane found facing up (after a wall, the largest) needs only this share of the valid patches: a
    #: floor seen as a band below a wall that fills the view.
    ground_min_plane_fraction: float = 0.01
    #: The frame's outline: patches within this many pixels of the image border (Kinect frames have a rim
    #: of up to about 30 pixels without readings).
    outline_band_px: int = 32

    #: Objects smaller than this (pixels) are dropped.
    min_object_px: int = 300
    #: An object touching the outline with more than this share of its patches near a support plane
    #: (within ``sliver_distance_m``) is a sliver of a support surface, not an object, unless a patch of it
    #: rises more than ``sliver_max_rise_m`` off the support planes (a candelabra lying on the floor, its
    #: candle up; 0 = no exception).
    sliver_plane_fraction: float = 0.5
    sliver_distance_m: float = 0.03
    sliver_max_rise_m: float = 0.1
    #: An object is dropped as a wall sliver when it touches the outline and is thinner than this, pixels.
    sliver_width_px: int = 12
    #: Join a fragment split off by occlusion into the object in front of it when its footprint on the
    #: support plane lies within the object's footprint grown by this margin (metres) ...
    join_margin_m: float = 0.04
    #: ... by at least this share of its patches, and it has at most this many times the object's size.
    join_inside_fraction: float = 0.8
    join_max_size_ratio: float = 1.0
    #: ... and, not behind it, whatever its size, when it reaches no higher above the first plane than the object
    #: (highest patches, within ``join_below_m``) and its footprint lies within the object's grown by
    #: ``join_below_margin_m`` (a leg under a table top seen edge-on, a stem under a shade); behind it, when it
    #: reaches at least ``join_below_behind_m`` less high (an animal's far legs, a chair's base behind its seat).
    join_below_m: float = 0.0
    join_below_margin_m: float = 0.08
    join_below_behind_m: float = 0.08
    #: A region standing on the first plane joins a region above it, not cut by the image's sides or bottom and on no
    #: table top, whose footprint lies within its own grown by ``join_below_margin_m``, when the upper one's lowest
    #: patch is more than this (metres) above its highest: what connects them is out of view (an office chair's seat
    #: over its base, the gas spring hidden behind the back; 0 = off).
    overhang_gap_m: float = 0.03
    #: A region floating above the first plane by more than ``float_min_height_m`` with nothing under it joins the
    #: nearest region (3-D distance between patches) within ``float_join_m`` among those within
    #: ``float_reach_patches`` in the image (0 = off): a candle whose thin arm the sensor lost. Nothing under it: no
    #: patch of another region within ``float_look_patches`` below its bottom edge in the image that is nearer, or
    #: at most ``float_hold_m`` (or the depth-jump threshold) farther.
    float_min_height_m: float = 0.05
    float_join_m: float = 0.3
    float_reach_patches: int = 8
    float_look_patches: int = 3
    float_hold_m: float = 0.15
    #: Legs cut off at the top by the image's upper edge, standing on the first plane, each with a footprint under
    #: ``legs_max_area_m2``, whose footprints' centres lie within ``legs_join_m`` of each other are one object
    #: (a table's legs under a top out of view; 0 = off).
    legs_join_m: float = 1.0
    legs_max_area_m2: float = 0.01
    #: A post (footprint at most ``post_max_width_m`` wide, lowest patch within ``post_foot_m`` of the ground)
    #: joins the object just above its top in the image (within ``post_look_patches`` rows) when that object is
    #: no farther than the post's top and lies from the post's height up to ``post_gap_m`` above it there, in at
    #: least half the post's top columns: a table's far legs under a top seen edge-on, an animal's far legs under
    #: its belly (0 = off).
    post_gap_m: float = 0.1
    post_foot_m: float = 0.1
    post_max_width_m: float = 0.08
    #: A flat strip (all patches within ``strip_spread_m`` of one height, above ``post_foot_m``) joins the larger
    #: neighbouring object whose highest patch lies at that height: a table top seen at a grazing angle (0 = off).
    strip_spread_m: float = 0.02
    post_look_patches: int = 2
    #: Two objects a nearer one (or a stretch without readings) cuts apart in the image are one: along at least
    #: ``hidden_min_rows`` patch rows their facing ends lie within ``hidden_gap_m`` of each other in 3-D and within
    #: ``hidden_rise_m`` of one height, with only patches nearer than both ends (by the depth-jump threshold) or
    #: without a reading between them (no readings only, between ends at one depth: beside a nearer object that
    #: is the projector's shadow), and along none of the rows where their ends are that close anything else
    #: between them (the floor between two chairs), and both reach within ``hidden_rise_m`` of one height (not a
    #: vase on a table): a table top cut in two by a guitar leaning on it (0 = off).
    hidden_gap_m: float = 0.6
    hidden_rise_m: float = 0.05
    hidden_min_rows: int = 2
    #: Two neighbouring objects join when the learned merge (``service.segmentation.merge``) gives them at least
    #: this probability of lying on one object (above 1 = off).
    merge_min_probability: float = 0.6
    #: After the merge, an object is dropped when the learned objectness (``service.segmentation.objectness``) gives
    #: it less than this probability of being a whole object (0 = off).
    min_object_probability: float = 0.15
    #: A further plane not parallel to the first is a wall only when at most this share of the valid patches lies
    #: more than ``wall_behind_m`` behind it (nothing is seen through a wall; the floor beyond a cupboard's front).
    wall_max_behind_fraction: float = 0.02
    wall_behind_m: float = 0.1
    #: Table tops: a support plane within ``table_angle_deg`` of parallel to the ground (``ground_min_up``) and at
    #: least ``table_min_height_m`` nearer the camera is a raised surface (found with ``table_min_plane_fraction`` of
    #: the valid patches, not ``min_extra_plane_fraction``, wherever it lies). Its connected pieces of at least
    #: ``table_min_area_m2`` (convex hull on the plane) still cut the objects standing on them off, but are
    #: objects themselves, with the fragments next to them that lie below (no more than ``table_above_m`` above)
    #: the top's own plane and within its footprint grown by ``table_margin_m`` for ``table_inside_fraction`` of
    #: their patches (legs, apron). Smaller pieces are no support; pieces linked to the floor are a fold of it.
    table_angle_deg: float = 10.0
    table_min_plane_fraction: float = 0.01
    table_min_height_m: float = 0.2
    table_min_area_m2: float = 0.25
    table_above_m: float = 0.03
    table_margin_m: float = 0.2
    table_inside_fraction: float = 0.5

    #: Parts: neighbouring patches meet convexly when (n_i - n_j).(x_i - x_j) > 0 or their normals differ
    #: by less than this angle (LCCP's concavity tolerance); concave pairs are cut.
    concavity_tolerance_deg: float = 8.0
    #: Convexity is tested between patches this many patches apart (1 = neighbours).
    convexity_stride_patches: int = 2
    #: Parts smaller than this (pixels) merge into the neighbour they share the longest border with.
    min_part_px: int = 150
    #: ... and so do strips thinner than this on average (pixels area over the longer side of their box).
    min_part_thickness_px: float = 8.0
    #: Stacked objects (``service.segmentation.stacks``): a part of at least ``stack_min_part_px`` pixels is an object
    #: of its own when it stands on a neighbouring part's flat top (meets it within ``stack_gap_m`` of that top's
    #: height; 0 = off) with a top of its own ``stack_min_rise_m`` higher, at least ``stack_min_top_px`` pixels and
    #: ``stack_min_top_share`` of its pixels facing up (within ``stack_up_deg`` of the ground's normal; the lower top
    #: needs as many pixels), a footprint at least ``stack_min_width_m`` wide and ``stack_min_over_share`` of its top
    #: over the lower part's footprint: a box on a box, a can on a can.
    stack_gap_m: float = 0.03
    stack_min_part_px: int = 1000
    stack_min_top_px: int = 300
    stack_min_top_share: float = 0.1
    stack_min_rise_m: float = 0.03
    stack_up_deg: float = 25.0
    stack_min_width_m: float = 0.05
    stack_min_over_share: float = 0.3
    #: Bounds: at most this many parts per object and segments per frame (smallest merged/dropped first).
    max_parts_per_object: int = 24
    max_segments: int = 256

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"SegmenterParams.{f.name} must be a finite number, got {value!r}")
            if value < 0:
                raise ValueError(f"SegmenterParams.{f.name} must be >= 0, got {value!r}")
            if f.type == "int" and not isinstance(value, int):
                raise ValueError(f"SegmenterParams.{f.name} must be an integer, got {value!r}")
        if self.patch_px < 1 or self.normal_window_patches < 1 or self.normal_window_patches % 2 == 0:
            raise ValueError("SegmenterParams: patch_px must be >= 1 and normal_window_patches odd")
        if self.convexity_stride_patches < 1 or self.max_segments < 1 or self.max_parts_per_object < 1:
            raise ValueError("SegmenterParams: convexity_stride_patches, max_segments, max_parts_per_object >= 1")
        if self.max_segments > 65535:
            raise ValueError("SegmenterParams.max_segments must fit uint16 (<= 65535)")

    def to_dict(self) -> dict[str, int | float]:
        """JSON-ready dict of every parameter."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SegmenterParams:
        """Parameters from :meth:`to_dict` output; unknown keys raise, missing keys take the defaults."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown segmenter parameters {unknown}")
        types = {f.name: f.type for f in dataclasses.fields(cls)}
        values = {}
        for key, value in data.items():
            if types[key] == "int" and isinstance(value, float) and value.is_integer():
                value = int(value)
            values[key] = value
        return cls(**values)

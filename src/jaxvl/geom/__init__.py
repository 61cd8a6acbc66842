"""Geometry kernels: SDFs, EMD, grid splatting, IoU, part selectors, break/split checks.

Modules: `sdf` (signed distances of rigid primitives and frames), `emd` (debiased Sinkhorn
divergence, O(n + m) memory, envelope-theorem gradient), `grid` (B-spline mass splatting,
IoU), `parts` (part selector masks), `topology` (no-break pairs and penalty, components).
"""

from jaxvl.geom.emd import sinkhorn_divergence, sinkhorn_potentials
from jaxvl.geom.grid import bspline_weights, iou, occupancy, soft_iou, splat
from jaxvl.geom.parts import PART_NAMES, part_mask
from jaxvl.geom.sdf import (
    SDF_KINDS,
    euler_to_matrix,
    safe_norm,
    sdf_box,
    sdf_capsule,
    sdf_cylinder,
    sdf_difference,
    sdf_in_frame,
    sdf_intersection,
    sdf_rounded_box,
    sdf_smooth_union,
    sdf_sphere,
    sdf_union,
    to_body_frame,
)
from jaxvl.geom.topology import (
    NO_BREAK_K,
    NO_BREAK_MARGIN,
    NO_BREAK_RADIUS,
    connected_components,
    count_components,
    is_broken,
    neighbour_pairs,
    no_break_loss,
    pair_lengths,
)

__all__ = [
    "NO_BREAK_K",
    "NO_BREAK_MARGIN",
    "NO_BREAK_RADIUS",
    "PART_NAMES",
    "SDF_KINDS",
    "bspline_weights",
    "connected_components",
    "count_components",
    "euler_to_matrix",
    "iou",
    "is_broken",
    "neighbour_pairs",
    "no_break_loss",
    "occupancy",
    "pair_lengths",
    "part_mask",
    "safe_norm",
    "sdf_box",
    "sdf_capsule",
    "sdf_cylinder",
    "sdf_difference",
    "sdf_in_frame",
    "sdf_intersection",
    "sdf_rounded_box",
    "sdf_smooth_union",
    "sdf_sphere",
    "sdf_union",
    "sinkhorn_divergence",
    "sinkhorn_potentials",
    "soft_iou",
    "splat",
    "to_body_frame",
]

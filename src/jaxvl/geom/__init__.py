"""Geometry kernels: SDFs, EMD, grid splatting, IoU, part selectors, break/split checks."""

from jaxvl.geom.sdf import (
    SDF_KINDS,
    euler_to_matrix,
    safe_norm,
    sdf_box,
    sdf_capsule,
    sdf_cylinder,
    sdf_in_frame,
    sdf_sphere,
    to_body_frame,
)

__all__ = [
    "SDF_KINDS",
    "euler_to_matrix",
    "safe_norm",
    "sdf_box",
    "sdf_capsule",
    "sdf_cylinder",
    "sdf_in_frame",
    "sdf_sphere",
    "to_body_frame",
]

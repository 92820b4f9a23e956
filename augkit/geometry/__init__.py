"""Geometry of augkit (numpy only). Conventions: :mod:`augkit.geometry.conventions`."""

from augkit.geometry.boxes import (
    box_center,
    box_dims_lhw,
    box_extents,
    box_rotation_quat,
    box_to_corners,
    box_to_lift_params,
    corners_to_box,
    lift_box_corners,
    points_in_boxes,
    ray_box_slabs,
)
from augkit.geometry.camera import backproject, corners_to_box2d, project, rect_to_velo, split_P, velo_to_rect
from augkit.geometry.iou import bev_iou, bev_iou_pairs, box3d_iou, box3d_iou_pairs, iou_2d
from augkit.geometry.rotations import (
    allo_to_ego,
    ego_to_allo,
    matrix_to_quat,
    matrix_to_yaw,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_to_matrix,
    ray_rotation,
    wrap_angle,
    yaw_allo_to_ego,
    yaw_ego_to_allo,
    yaw_to_matrix,
    yaw_to_quat,
)

__all__ = [n for n in dir() if not n.startswith("_")]

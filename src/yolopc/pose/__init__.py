"""Pose of tea shoots from their keypoints: image angles and lengths, and 3D with a depth map."""

from yolopc.pose.depth import back_project, back_project_points, shoot_3d
from yolopc.pose.geometry import (
    angle_between_deg,
    segment_length,
    shoot_pose,
    signed_angle_from_up_deg,
    usable_keypoints,
)

__all__ = [
    "angle_between_deg",
    "back_project",
    "back_project_points",
    "segment_length",
    "shoot_3d",
    "shoot_pose",
    "signed_angle_from_up_deg",
    "usable_keypoints",
]

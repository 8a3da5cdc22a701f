"""The one geometry layer: cameras, poses, projection, warping and alignment.

Everything else in neslam calls these functions for projection, pose and warping math.
"""

from neslam.geometry.align import (
    apply_similarity,
    horn,
    ransac_rigid,
    similarity_matrix,
    umeyama,
)
from neslam.geometry.camera import (
    PRESETS,
    Intrinsics,
    pixel_grid,
    preset,
    ray_directions,
    undistort_maps,
)
from neslam.geometry.jacobians import projection_pose_jacobian, ray_pose_jacobian, skew
from neslam.geometry.pose import (
    PoseParameter,
    compose,
    convert_camera_convention,
    is_valid_pose,
    look_at,
    make_pose,
    matrix_to_quat_xyzw,
    matrix_to_tum,
    orthonormalize,
    pose_distance,
    pose_inverse,
    quat_xyzw_to_matrix,
    relative_pose,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
    tum_to_matrix,
)
from neslam.geometry.projection import (
    backproject_depth,
    depth_to_world_points,
    in_frustum,
    pixel_rays,
    project,
    transform_points,
    unproject,
    world_to_pixels,
)
from neslam.geometry.raycast import cast_mesh, make_intersector, render_mesh_depth
from neslam.geometry.visibility import depth_agreement, depth_visibility, nearest_depth
from neslam.geometry.warp import (
    depth_consistency,
    reproject_depth,
    splat_depth,
    warp_frame_depth,
    warp_homography,
)

__all__ = [
    "Intrinsics", "PRESETS", "PoseParameter", "apply_similarity", "backproject_depth",
    "cast_mesh", "compose", "convert_camera_convention", "depth_consistency",
    "depth_to_world_points", "depth_agreement", "depth_visibility", "nearest_depth",
    "horn", "ransac_rigid", "in_frustum", "is_valid_pose", "look_at", "make_intersector",
    "make_pose",
    "matrix_to_quat_xyzw", "matrix_to_tum", "orthonormalize", "pixel_grid", "pixel_rays",
    "pose_distance", "pose_inverse",
    "preset", "project", "projection_pose_jacobian", "quat_xyzw_to_matrix",
    "ray_directions", "ray_pose_jacobian", "relative_pose",
    "render_mesh_depth", "reproject_depth", "se3_exp", "se3_log", "similarity_matrix", "skew",
    "so3_exp", "so3_log", "splat_depth", "transform_points", "tum_to_matrix", "umeyama",
    "undistort_maps", "unproject", "warp_frame_depth", "warp_homography", "world_to_pixels",
]

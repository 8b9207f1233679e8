"""Point clouds: unprojection, mask resampling and fusion, filters, table plane, DBSCAN, and the
object-extraction chain of the paper."""

from graspview.pointcloud.cluster import dbscan_labels, largest_cluster_mask
from graspview.pointcloud.extract import (
    ExtractionConfig,
    ExtractionResult,
    StepCount,
    extract_object,
)
from graspview.pointcloud.filters import (
    VoxelGrid,
    radius_outlier_mask,
    statistical_outlier_mask,
    voxel_downsample,
    workspace_mask,
)
from graspview.pointcloud.masks import (
    boundary_band,
    fuse_masks,
    fuse_view_masks,
    resize_mask_nearest,
)
from graspview.pointcloud.plane import PlaneFit, fit_plane_ransac
from graspview.pointcloud.unproject import depth_mask, depth_to_points, point_map

__all__ = [
    "ExtractionConfig",
    "ExtractionResult",
    "PlaneFit",
    "StepCount",
    "VoxelGrid",
    "boundary_band",
    "dbscan_labels",
    "depth_mask",
    "depth_to_points",
    "extract_object",
    "fit_plane_ransac",
    "fuse_masks",
    "fuse_view_masks",
    "largest_cluster_mask",
    "point_map",
    "radius_outlier_mask",
    "resize_mask_nearest",
    "statistical_outlier_mask",
    "voxel_downsample",
    "workspace_mask",
]

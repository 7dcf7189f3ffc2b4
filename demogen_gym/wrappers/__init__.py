"""Gymnasium wrappers: point-cloud observation stack.

* :class:`BackprojectDepth`, :class:`CropPointCloud`, :class:`FilterPointCloudOutliers`,
  :class:`SamplePointCloud` (``demogen_gym.wrappers.point_cloud``).
"""

from demogen_gym.wrappers.point_cloud import (
    BackprojectDepth,
    CropPointCloud,
    FilterPointCloudOutliers,
    SamplePointCloud,
)

__all__ = ["BackprojectDepth", "CropPointCloud", "FilterPointCloudOutliers", "SamplePointCloud"]

"""Exceptions raised at the ROS boundary of bag_dynamics_predictor."""


class BagDynamicsError(Exception):
    """Base class of every error this package raises on bad input."""


class PointCloudError(BagDynamicsError, ValueError):
    """A PointCloud2 does not follow the keypoint or sphere cloud convention."""

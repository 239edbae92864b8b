# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Exceptions bag_dynamics raises on bad input; each message names what is wrong."""


class BagDynamicsError(Exception):
    """Base class of every error bag_dynamics raises on bad input or data."""


class PointCloudError(BagDynamicsError, ValueError):
    """A point cloud does not follow the keypoint or sphere cloud convention."""


class DatasetError(BagDynamicsError):
    """A dataset file (HDF5, pickle, bag) is missing, malformed or inconsistent."""


class UnsafePickleError(DatasetError):
    """A pickle asks for something other than plain containers and numpy arrays."""


class ConfigError(BagDynamicsError, ValueError):
    """A configuration value is out of range or inconsistent."""

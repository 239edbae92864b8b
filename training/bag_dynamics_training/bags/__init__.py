# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""rosbag2 (MCAP) dataset bags: schema, conversion from HDF5, reading back."""

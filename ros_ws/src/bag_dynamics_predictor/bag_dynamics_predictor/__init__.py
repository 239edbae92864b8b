# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""ROS 2 side of bag_dynamics: message conversions and the predictor node."""

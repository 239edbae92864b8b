# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Offline side of bag_dynamics: simulation, datasets, training, export, evaluation.

Nothing in this package imports ROS: it runs on a machine without a ROS install.
"""

__version__ = "0.1.0"

# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Graph-network dynamics: APM, PPM, two-stage and mixed-horizon prediction."""

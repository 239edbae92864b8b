# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Model-predictive planning with a bundle: score candidate actions by their predicted rollouts."""

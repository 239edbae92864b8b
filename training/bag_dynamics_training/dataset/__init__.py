# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Training data from dataset bags: decoded-episode cache and horizon samples."""

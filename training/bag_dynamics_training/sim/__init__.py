# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The MuJoCo bag world: the tote-bag mesh, the scene, the actions, recording."""

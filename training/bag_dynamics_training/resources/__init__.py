# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0

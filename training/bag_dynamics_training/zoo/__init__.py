# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The model zoo: every task simulated, converted, trained, exported, evaluated and summarized, run by Ray."""

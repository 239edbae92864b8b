# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
The launch file's parameter overrides, without ``launch`` (importable anywhere).

A launch argument the user did not pass is empty and overrides nothing, so
the parameters file wins over the node's defaults and only what is given on
the command line wins over the file: ``task:=5`` in a user YAML is kept
unless ``task:=...`` is passed too.
"""

from __future__ import annotations

from bag_dynamics_training.errors import BagDynamicsError

# Launch arguments that set a node parameter when given, and how their text becomes its value.
OVERRIDES = {"task": int, "bundle_path": str, "use_sim_time": lambda text: text.strip().lower() == "true"}


def parameter_overrides(arguments: dict[str, str]) -> dict[str, object]:
    """Return the node parameters to set from the launch arguments that were given (non-empty)."""
    out: dict[str, object] = {}
    for name, convert in OVERRIDES.items():
        text = arguments.get(name, "")
        if not text:
            continue
        if name == "use_sim_time" and text.strip().lower() not in ("true", "false"):
            raise BagDynamicsError(f"launch argument use_sim_time is {text!r}; allowed: true, false")
        try:
            out[name] = convert(text)
        except ValueError as error:
            raise BagDynamicsError(f"launch argument {name} is {text!r}: {error}") from error
    return out

# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Limits: every bound refuses with the field and the value named; bad limits are refused too."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bag_dynamics_predictor.limits import Limits, RequestError
from bag_dynamics_training.errors import BagDynamicsError


def test_values_inside_the_limits_pass():
    limits = Limits()
    limits.positions(np.array([[9.9, -9.9, 0.0]]), "keypoints")
    limits.positions(np.zeros((0, 3)), "spheres")  # no spheres is a scene
    limits.radii(np.array([0.03, 1.0]), "radius")
    limits.sphere_count(64, "spheres")
    limits.time_step(0.001)
    limits.time_step(10.0)
    limits.radius(0.0)
    limits.action_sizes([2001] * 32, "request")


@pytest.mark.parametrize(
    ("check", "message"),
    [
        (lambda lim: lim.positions(np.array([[0.0, 0.0, 0.0], [0.0, 1e30, 0.0]]), "keypoints"),
         r"keypoints\[1\] is \[0.0, 1e\+30, 0.0\]: beyond the workspace limit of 10.0 m"),
        (lambda lim: lim.positions(np.array([[math.nan, 0.0, 0.0]]), "keypoints"), "keypoints contain NaN"),
        (lambda lim: lim.positions(np.array([[-math.inf, 0.0, 0.0]]), "spheres"), "spheres contain NaN or infinite"),
        (lambda lim: lim.radii(np.array([0.03, 2.0]), "radius"), r"radius\[1\] is 2.0 m: larger than max_radius 1.0"),
        (lambda lim: lim.sphere_count(65, "sphere cloud"), "sphere cloud has 65 spheres: more than max_spheres 64"),
        (lambda lim: lim.time_step(1e300), r"time_step must be in \[0.001, 10.0\] seconds, got 1e\+300"),
        (lambda lim: lim.time_step(math.nan), r"got nan"),
        (lambda lim: lim.time_step(0.0009), r"got 0.0009"),
        (lambda lim: lim.radius(-1e-9), r"radius must be in \[0, 1.0\] metres"),
        (lambda lim: lim.radius(math.inf), r"got inf"),
        (lambda lim: lim.action_sizes([2002]), r"action has 2002 positions, more than max_action_positions \(2001\)"),
        (lambda lim: lim.action_sizes([11, 2002], "request"), r"actions\[1\] has 2002 positions"),
        (lambda lim: lim.action_sizes([2001] * 33, "request"),
         r"the request carries 66033 positions in all, more than max_request_positions \(65536\)"),
    ],
)  # fmt: skip
def test_each_bound_refuses_with_field_and_value(check, message):
    with pytest.raises(RequestError, match=message):
        check(Limits())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(workspace_limit=0.0), "workspace_limit must be finite and > 0"),
        (dict(max_radius=math.inf), "max_radius must be finite and > 0"),
        (dict(min_time_step=2.0, max_time_step=1.0), "min_time_step 2.0 > max_time_step 1.0"),
        (dict(max_spheres=-1), "max_spheres must be >= 0"),
        (dict(max_request_positions=1), "max_request_positions must be >= 2"),
    ],
)
def test_bad_limits_are_refused(kwargs, message):
    with pytest.raises(BagDynamicsError, match=message):
        Limits(**kwargs)

"""Rollout markers: a DELETEALL, then per step a line list of the keypoint
edges and a sphere per free sphere, at the predicted positions."""

from __future__ import annotations

import numpy as np
from bag_dynamics_predictor.markers import edges, rollout_markers
from std_msgs.msg import Header
from support import SMALL_SPEC
from visualization_msgs.msg import Marker


def test_markers_draw_every_step_at_the_predicted_positions():
    rng = np.random.default_rng(0)
    steps, k, m = 4, SMALL_SPEC.num_keypoints, 2
    kp = rng.normal(size=(steps, k, 3)).astype(np.float32)
    sp = rng.normal(size=(steps, m, 3)).astype(np.float32)
    pairs = edges(SMALL_SPEC.connectivity())
    assert len(pairs) == int(SMALL_SPEC.connectivity().sum()) // 2 and (pairs[:, 0] < pairs[:, 1]).all()
    out = rollout_markers(Header(frame_id="world"), kp, sp, np.array([0.03, 0.05]), pairs).markers
    assert out[0].action == Marker.DELETEALL
    lines = [x for x in out if x.ns == "keypoints"]
    balls = [x for x in out if x.ns == "spheres"]
    assert [x.id for x in lines] == list(range(steps)) and len(balls) == steps * m
    assert len({x.id for x in balls}) == steps * m
    last = lines[-1]
    assert last.type == Marker.LINE_LIST and len(last.points) == 2 * len(pairs)
    i, j = pairs[0]
    np.testing.assert_allclose([last.points[0].x, last.points[0].y, last.points[0].z], kp[-1, i], rtol=1e-6)
    np.testing.assert_allclose([last.points[1].x, last.points[1].y, last.points[1].z], kp[-1, j], rtol=1e-6)
    ball = balls[-1]  # last step, second sphere
    assert ball.scale.x == 0.1 and ball.header.frame_id == "world"
    np.testing.assert_allclose([ball.pose.position.x, ball.pose.position.y], sp[-1, 1, :2], rtol=1e-6)
    assert lines[0].color.a < lines[-1].color.a == 1.0  # the final step stands out
    assert lines[0].color.b > lines[-1].color.b  # and the colour fades from first to last

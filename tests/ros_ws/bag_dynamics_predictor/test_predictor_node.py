"""predictor_node over real DDS: the installed executable (what `ros2 run`
starts) in its own process, with a small untrained bundle."""

from __future__ import annotations

import importlib.util
import math
import os
import signal

import numpy as np
import pytest
from support import ROOT, SMALL_SPEC, make_bundle, wait_for_line

from .conftest import EXECUTABLE, Client, K, start_node


def refused_action(client, node, keypoints, spheres):
    """Publish the clouds, then (once the node has them) an action; the node's warning line about it."""
    client.publish_clouds(keypoints, spheres)
    client.action_pub.publish(action())
    return wait_for_line(node, "ignored action", timeout=20)[-1]


def clouds(frame="world", keypoints=K, nan=False, nanosec=0, shift=0.0, spheres=1):
    from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud
    from std_msgs.msg import Header

    rng = np.random.default_rng(0)
    header = Header(frame_id=frame)
    header.stamp.sec, header.stamp.nanosec = 100, nanosec
    kp = rng.uniform(-0.1, 0.1, (keypoints, 3)).astype(np.float32) + np.float32(shift)
    kp_cloud = keypoints_to_cloud(kp, np.zeros(keypoints, bool), header)
    if nan:
        data = bytearray(bytes(kp_cloud.data))
        data[0:4] = np.float32(np.nan).tobytes()
        kp_cloud.data = bytes(data)
    centres = np.array([[0.2, 0.0, 0.03], [0.0, 0.25, 0.03]])[:spheres] + shift
    return kp_cloud, spheres_to_cloud(centres, np.full(spheres, 0.03), header)


def action(points=11, frame="world", controlled=0, radius=0.03):
    from bag_dynamics_msgs.msg import Action
    from geometry_msgs.msg import Point

    a = Action(controlled_object=controlled, radius=radius, time_step=0.1)
    a.header.frame_id = frame
    a.positions = [Point(x=0.3 - 0.01 * k, y=0.0, z=0.03) for k in range(points)]
    return a


def request(steps=10, mode=3, **kw):
    from bag_dynamics_msgs.srv import PredictRollout

    r = PredictRollout.Request(steps=steps, mode=mode, include_poses=kw.get("include_poses", False))
    r.keypoints, r.spheres = clouds(**{k: v for k, v in kw.items() if k in ("frame", "keypoints", "nan", "shift")})
    if "sphere_frame" in kw:  # a header of its own: the two clouds share one
        from std_msgs.msg import Header

        r.spheres.header = Header(stamp=r.keypoints.header.stamp, frame_id=kw["sphere_frame"])
    r.action = action(**{k: v for k, v in kw.items() if k in ("points", "controlled", "radius")},
                      frame=kw.get("action_frame", "world"))  # fmt: skip
    if "time_step" in kw:
        r.action.time_step = kw["time_step"]
    if kw.get("nan_action"):
        r.action.positions[3].y = math.nan
    if kw.get("far_action"):
        r.action.positions[3].y = 1e30
    return r


@pytest.mark.dds
@pytest.mark.parametrize(("mode", "name"), [(1, "one-stage"), (2, "two-stage"), (3, "mixed-horizon"),
                                            (0, "mixed-horizon")])  # fmt: skip
def test_service_predicts_in_each_mode(service_client, mode, name):
    response = service_client.call(request(steps=10, mode=mode, include_poses=True))
    assert response.success, response.message
    assert response.message == f"predicted 10 steps ({name})"
    rollout = response.rollout
    assert (
        rollout.mode == (mode or 3) and rollout.header.frame_id == "world" and rollout.time_step == pytest.approx(0.1)
    )
    assert len(rollout.keypoints) == len(rollout.spheres) == 10
    assert all(len(p.poses) == K for p in rollout.keypoints) and len(rollout.spheres[0].poses) == 1
    assert rollout.keypoints[2].header.stamp.sec == 100 and rollout.keypoints[2].header.stamp.nanosec == 300_000_000
    assert all(math.isfinite(p.position.x) and abs(p.position.x) < 10 for p in rollout.keypoints[-1].poses)


@pytest.mark.dds
def test_each_mode_is_the_bundles_own_rollout(service_client, bundle):
    """The node's answer in each mode equals the bundle's predictor run offline on
    the same scene, and the three modes differ (the fixture's APM splits the nodes)."""
    import torch
    from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres
    from bag_dynamics_predictor.rollout_adapter import rollout_arrays
    from bag_dynamics_training.model.bundle import load_bundle

    predictor = load_bundle(bundle).predictor
    kp_cloud, sp_cloud = clouds()
    kp, sp = cloud_to_keypoints(kp_cloud), cloud_to_spheres(sp_cloud)
    trajectory = torch.tensor([[[p.x, p.y, p.z] for p in action().positions]], dtype=torch.float32)
    scene = (torch.from_numpy(kp.positions[None]), torch.from_numpy(kp.grasped[None]),
             torch.from_numpy(SMALL_SPEC.connectivity()), torch.from_numpy(sp.positions[None]),
             torch.from_numpy(sp.radii[None]), torch.ones(1, 1, dtype=torch.bool))  # fmt: skip
    finals = {}
    for mode in (1, 2, 3):
        response = service_client.call(request(steps=10, mode=mode))
        got = rollout_arrays(response.rollout)[0][-1]
        with torch.inference_mode():
            expected, _ = predictor.rollout(mode, 10, *scene, trajectory, torch.tensor([0.03]), scene[0], scene[3])
        np.testing.assert_allclose(got, expected[0, -1].numpy(), atol=1e-5, err_msg=f"mode {mode}")
        finals[mode] = got
    assert not np.allclose(finals[1], finals[2]) and not np.allclose(finals[2], finals[3])


BAD_REQUESTS = {
    "unknown mode": (dict(mode=9), "unknown mode 9"),
    "zero steps": (dict(steps=0), "steps must be 1 .. 20 (max_steps), got 0"),
    "too many steps": (dict(steps=21, points=22), "steps must be 1 .. 20 (max_steps), got 21"),
    "short trajectory": (dict(steps=10, points=5), "a 10-step rollout needs 11 action positions, got 5"),
    "keypoint count": (dict(keypoints=31), "keypoint cloud has 31 points, the bundle's task has 6"),
    "nan": (dict(nan=True), "point 0 has a NaN or infinite coordinate"),
    "frames": (dict(action_frame="base_link"), "action is in frame 'base_link', the clouds in 'world'"),
    "controlled object": (dict(controlled=1), "action controls object 1, the bundle's task controls 0"),
    "empty frame": (dict(frame="", action_frame=""), "keypoint cloud has an empty header.frame_id"),
    "cloud frames": (dict(sphere_frame="camera"), "sphere cloud is in frame 'camera', the keypoints in 'world'"),
    "not the bundle's frame": (
        dict(frame="camera_color_optical_frame", action_frame="camera_color_optical_frame"),
        "clouds are in frame 'camera_color_optical_frame': the bundle's models predict in its z-up frame 'world'",
    ),
    "zero time step": (dict(time_step=0.0), "action time_step must be in [0.001, 10.0] seconds, got 0.0"),
    "negative time step": (dict(time_step=-0.1), "action time_step must be in [0.001, 10.0] seconds, got -0.1"),
    "huge time step": (dict(time_step=1e300), "action time_step must be in [0.001, 10.0] seconds, got 1e+300"),
    "half the bundle's time step": (
        dict(time_step=0.05),
        "action time_step is 0.05 s, the bundle's models predict steps of 0.1 s",
    ),
    "twice the bundle's time step": (dict(time_step=0.2), "action time_step is 0.2 s, the bundle's models"),
    "negative radius": (dict(radius=-0.01), "action radius must be in [0, 1.0] metres, got -0.01"),
    "huge radius": (dict(radius=1e30), "action radius must be in [0, 1.0] metres, got 1e+30"),
    "far keypoints": (dict(shift=1e30), "beyond the workspace limit of 10.0 m per coordinate"),
    "far action": (dict(far_action=True), "action positions[3] is [0.27"),
    "nan action": (dict(nan_action=True), "action positions contain NaN or infinite values"),
}


@pytest.mark.dds
def test_every_bad_request_is_refused_with_a_reason(service_client):
    for case, (kwargs, message) in BAD_REQUESTS.items():
        response = service_client.call(request(**kwargs))
        assert not response.success, case
        assert message in response.message, (case, response.message)
    bad = request()
    bad.keypoints = bad.spheres  # a sphere cloud where keypoints belong: wrong fields
    response = service_client.call(bad)
    assert not response.success and "field 'grasped' is missing" in response.message
    assert service_client.call(request()).success  # and the node is still serving


def batch(trajectories, steps=10, mode=3, **kw):
    """A predict_rollouts request: the scene of request(), one action per trajectory."""
    from bag_dynamics_msgs.srv import PredictRollouts
    from geometry_msgs.msg import Point

    single = request(steps=steps, mode=mode, **kw)
    r = PredictRollouts.Request(steps=steps, mode=mode, keypoints=single.keypoints, spheres=single.spheres)
    for points in trajectories:
        a = action()
        a.positions = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
        r.actions.append(a)
    return r


def candidates(n=5, points=11):
    """n straight pushes at the bag from different sides and speeds."""
    out = []
    for i in range(n):
        angle, speed = 2 * math.pi * i / n, 0.005 + 0.003 * i
        start = np.array([0.3 * math.cos(angle), 0.3 * math.sin(angle), 0.03])
        out.append([start - speed * k * np.array([math.cos(angle), math.sin(angle), 0.0]) for k in range(points)])
    return out


@pytest.mark.dds
def test_batched_rollouts_equal_one_by_one(service_client):
    """Each of N candidates' rollouts, predicted as one batch, is the rollout the
    single service gives for that action, in every mode, PoseArrays (asked for) included; the candidates'
    one-stage rollouts differ."""
    from bag_dynamics_predictor.rollout_adapter import pose_array_points
    from geometry_msgs.msg import Point

    trajectories = candidates(5)  # more than one chunk of the predictor (4 scenes)
    for mode, name in ((1, "one-stage"), (2, "two-stage"), (3, "mixed-horizon")):
        asked = batch(trajectories, mode=mode)
        asked.include_poses = True
        response = service_client.call(asked)
        assert response.success, response.message
        assert response.message == f"predicted 5 candidates x 10 steps ({name})"
        assert len(response.rollouts) == 5
        finals = []
        for points, rollout in zip(trajectories, response.rollouts, strict=True):
            single = request(mode=mode, include_poses=True)
            single.action.positions = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
            expected = service_client.call(single)
            assert expected.success, expected.message
            assert rollout.mode == mode and rollout.header == expected.rollout.header
            for got_steps, want_steps in ((rollout.keypoints, expected.rollout.keypoints),
                                          (rollout.spheres, expected.rollout.spheres)):  # fmt: skip
                assert [g.header for g in got_steps] == [w.header for w in want_steps]
                got = np.array([pose_array_points(g) for g in got_steps])
                want = np.array([pose_array_points(w) for w in want_steps])
                np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5, err_msg=f"mode {mode}")
            finals.append(pose_array_points(rollout.keypoints[-1]))
        if mode == 1:  # the PPM reads the action (the APM may hold every node still in the other modes)
            assert all(not np.allclose(finals[0], f) for f in finals[1:])


@pytest.mark.dds
def test_answers_hold_flat_arrays_alone_unless_poses_are_asked_for(service_client):
    """Both services answer the rollouts' flat arrays alone by default; with include_poses
    the PoseArrays too, holding the same positions as the arrays of either answer."""
    from bag_dynamics_predictor.rollout_adapter import pose_array_points, rollout_arrays

    light = service_client.call(request(steps=10, mode=2))
    full = service_client.call(request(steps=10, mode=2, include_poses=True))
    assert full.success and light.success, (full.message, light.message)
    assert light.rollout.keypoints == [] and light.rollout.spheres == []
    assert len(full.rollout.keypoints) == len(full.rollout.spheres) == 10
    want = np.array([pose_array_points(p) for p in full.rollout.keypoints])
    for rollout in (full.rollout, light.rollout):
        kp, sp = rollout_arrays(rollout)
        assert kp.shape == (10, K, 3) and sp.shape == (10, 1, 3)
        np.testing.assert_array_equal(kp, want)
    assert light.rollout.header == full.rollout.header and light.rollout.mode == 2
    trajectories = candidates(3)
    light_batch = service_client.call(batch(trajectories, mode=1))
    full_request = batch(trajectories, mode=1)
    full_request.include_poses = True
    full_batch = service_client.call(full_request)
    assert full_batch.success and light_batch.success, (full_batch.message, light_batch.message)
    for f, g in zip(full_batch.rollouts, light_batch.rollouts, strict=True):
        assert g.keypoints == [] and g.spheres == [] and len(f.keypoints) == 10
        np.testing.assert_array_equal(rollout_arrays(g)[0], [pose_array_points(p) for p in f.keypoints])


@pytest.mark.dds
def test_every_bad_batched_request_is_refused_with_a_reason(service_client):
    from bag_dynamics_msgs.srv import PredictRollouts

    good = candidates(3)
    mixed = batch(good)
    mixed.actions[2].time_step = 0.2
    short = batch(good)
    short.actions[1].positions = short.actions[1].positions[:5]
    framed = batch(good)
    framed.actions[2].header.frame_id = "base_link"
    cases = {
        "no actions": (PredictRollouts.Request(steps=10), "a request needs 1 .. 256 actions (max_candidates), got 0"),
        "too many": (batch(candidates(257)), "a request needs 1 .. 256 actions (max_candidates), got 257"),
        "time steps": (mixed, "candidate actions must share one time_step, got [0.1, 0.2]"),
        "short candidate": (short, "actions[1]: a 10-step rollout needs 11 action positions, got 5"),
        "candidate frame": (framed, "actions[2]: action is in frame 'base_link', the clouds in 'world'"),
        "steps": (batch(good, steps=21), "steps must be 1 .. 20 (max_steps), got 21"),
        "mode": (batch(good, mode=9), "unknown mode 9"),
        "keypoints": (batch(good, keypoints=31), "keypoint cloud has 31 points, the bundle's task has 6"),
        # 256 x 300 positions (the default max_request_positions is 65536): refused before one is read.
        "request size": (
            batch(candidates(256, points=300)),
            "the request carries 76800 positions in all, more than max_request_positions (65536)",
        ),
        "action length": (
            batch(candidates(2, points=2002)),
            "actions[0] has 2002 positions, more than max_action_positions (2001)",
        ),
    }
    for case, (req, message) in cases.items():
        response = service_client.call(req)
        assert not response.success and not response.rollouts, case
        assert response.message == message or message in response.message, (case, response.message)
    assert service_client.call(batch(good)).success  # and the node is still serving


@pytest.mark.dds
def test_topic_path_and_latest_clouds(client, node):
    from bag_dynamics_msgs.srv import PredictRollout

    empty = PredictRollout.Request(steps=5, mode=2)
    empty.action = action()
    response = client.call(empty)
    assert not response.success and "no keypoints cloud received yet" in response.message

    kp, sp = clouds()
    bad_kp, _ = clouds(keypoints=31)
    # A good sphere cloud, then a bad keypoint cloud, then an action: the keypoints are what is refused.
    warning = refused_action(client, node, bad_kp, sp)
    assert "keypoint cloud has 31 points, the bundle's task has 6 (1 bad so far)" in warning
    assert not client.spin_until(lambda: bool(client.rollouts or client.finals), timeout=1.5)

    def publish_until_received():
        client.keypoints_pub.publish(kp)
        client.spheres_pub.publish(sp)
        client.action_pub.publish(action(points=8))
        return bool(client.rollouts) and bool(client.finals)

    assert client.spin_until(lambda: publish_until_received() and client.spin_until(
        lambda: bool(client.finals), timeout=0.3), timeout=30)  # fmt: skip
    rollout = client.rollouts[-1]
    assert len(rollout.keypoints) == 7 and rollout.mode == 3  # the node's default mode
    assert len(client.finals[-1].poses) == K
    # The final step's PoseArray carries the input's stamp (a future one makes RViz extrapolate tf);
    # the Rollout's own PoseArrays carry the step times.
    assert client.finals[-1].header.stamp == kp.header.stamp == rollout.header.stamp
    assert rollout.keypoints[-1].header.stamp.sec == 100 and rollout.keypoints[-1].header.stamp.nanosec == 700_000_000
    response = client.call(empty)  # the latest clouds now stand in for an empty request
    assert response.success and response.rollout.steps == 5


@pytest.mark.dds
def test_parameter_changes_are_checked(client):
    set_string = client.set_parameter
    refused = set_string("mode", "bogus")
    assert not refused.successful and "mode must be one of" in refused.reason
    assert set_string("mode", "one-stage").successful
    assert client.call(request(mode=0)).rollout.mode == 1


INSTALLED_BUNDLES = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "share" / "bag_dynamics_predictor"
INSTALLED_BUNDLES = INSTALLED_BUNDLES / "bundles"


@pytest.mark.dds
def test_task_parameter_selects_an_installed_bundle(processes, ros_domain):
    installed = sorted(int(p.name.removeprefix("task")) for p in INSTALLED_BUNDLES.glob("task*"))
    chosen = max(installed)  # not the default task 1
    process = start_node(processes, f"task:={chosen}")
    lines = wait_for_line(process, "loaded bundle", timeout=60)
    assert f"bundles/task{chosen}: task {chosen} (" in lines[-1]


@pytest.mark.dds
def test_ctrl_c_while_the_node_starts_ends_it_quietly(processes, ros_domain, bundle):
    # "loaded bundle" comes before the node activates and spins: a SIGINT then used to end the process
    # with a KeyboardInterrupt traceback from inside the activation (killed by the signal, status -2).
    process = start_node(processes, f"bundle_path:={bundle}")
    wait_for_line(process, "loaded bundle", timeout=60)
    os.killpg(process.pid, signal.SIGINT)
    output, _ = process.communicate(timeout=30)
    assert process.returncode == 0 and "Traceback" not in output, output


@pytest.mark.dds
def test_task_without_an_installed_bundle_is_refused(processes, ros_domain, tmp_path):
    # Every task has a committed bundle, so the refusal is shown with an install prefix of its own that
    # holds two of them, found first on AMENT_PREFIX_PATH (as an overlay workspace would be).
    prefix = tmp_path / "prefix"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "bag_dynamics_predictor").touch()
    bundles = prefix / "share" / "bag_dynamics_predictor" / "bundles"
    bundles.mkdir(parents=True)
    for task in (2, 7):
        (bundles / f"task{task}").symlink_to(INSTALLED_BUNDLES / f"task{task}")
    env = {**os.environ, "AMENT_PREFIX_PATH": f"{prefix}:{os.environ.get('AMENT_PREFIX_PATH', '')}"}
    process = start_node(processes, "task:=1", env=env)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 1, output
    assert "parameter task is 1: no bundle is installed for it (installed tasks: 2, 7)" in output
    # The same prefix serves a task it holds.
    process = start_node(processes, "task:=7", env=env)
    lines = wait_for_line(process, "loaded bundle", timeout=60)
    assert f"{bundles}/task7: task 7 (" in lines[-1]


@pytest.mark.dds
@pytest.mark.parametrize("damage", ["missing", "hash"])
def test_refuses_to_start_on_a_bad_bundle(processes, ros_domain, bundle, tmp_path, damage):
    import shutil

    if damage == "missing":
        path, expected = tmp_path / "nope", "no such bundle folder"
    else:
        path = tmp_path / "b"
        shutil.copytree(bundle, path)
        with (path / "predictor.pt").open("ab") as f:
            f.write(b"x")
        expected = "predictor.pt: sha256 is"
    process = start_node(processes, f"bundle_path:={path}")
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 1
    assert "cannot start" in output and expected in output


def test_the_executable_is_where_ros2_run_looks():
    assert EXECUTABLE.is_file() and EXECUTABLE.stat().st_mode & 0o111
    first = EXECUTABLE.read_text().splitlines()[0]
    assert first.startswith("#!") and "python" in first


@pytest.mark.dds
def test_a_history_bundle_needs_the_previous_state(history_client):
    from bag_dynamics_predictor.rollout_adapter import rollout_arrays

    client = history_client
    refused = client.call(request())
    assert not refused.success and "this bundle uses motion history" in refused.message
    moving = request()
    moving.keypoints, moving.spheres = clouds(nanosec=100_000_000)
    moving.previous_keypoints, moving.previous_spheres = clouds(shift=-0.004)
    still = request()
    still.previous_keypoints, still.previous_spheres = still.keypoints, still.spheres
    a, b = client.call(moving), client.call(still)
    assert a.success and b.success, (a.message, b.message)
    assert not np.array_equal(rollout_arrays(a.rollout)[0][0], rollout_arrays(b.rollout)[0][0])  # history read
    other = request()
    other.previous_keypoints, other.previous_spheres = clouds(spheres=2)
    response = client.call(other)
    assert not response.success and "previous sphere cloud has 2 spheres, the current one 1" in response.message
    for case, (previous, message) in _stamp_cases().items():
        bad = request()
        bad.keypoints, bad.spheres = clouds(nanosec=100_000_000)
        bad.previous_keypoints, bad.previous_spheres = previous
        response = client.call(bad)
        assert not response.success and message in response.message, (case, response.message)
    lonely = request()
    lonely.keypoints = lonely.keypoints.__class__()
    lonely.previous_keypoints, lonely.previous_spheres = clouds()
    response = client.call(lonely)
    assert not response.success and "previous clouds were given without the current ones" in response.message


def _stamp_cases():
    """Previous clouds that are not one step (0.1 s) before current clouds stamped 100.1 s."""
    from std_msgs.msg import Header

    def restamped(sec, nanosec, sphere_sec=None, frame="world", sphere_frame="world"):
        kp, sp = clouds(shift=-0.004)
        kp.header = Header(frame_id=frame)
        kp.header.stamp.sec, kp.header.stamp.nanosec = sec, nanosec
        sp.header = Header(frame_id=sphere_frame)
        sp.header.stamp.sec, sp.header.stamp.nanosec = sec if sphere_sec is None else sphere_sec, nanosec
        return kp, sp

    before = "it must be one time step (0.1 s, within 0.05 s) before it"
    return {
        "equal stamp, other points": (restamped(100, 100_000_000), "stamped 0.000 s before the current one; " + before),
        "after the current": (restamped(100, 200_000_000), "stamped -0.100 s before the current one"),
        "an hour before": (restamped(100 - 3600, 100_000_000), "stamped 3600.000 s before the current one"),
        "previous spheres an hour older": (restamped(100, 0, sphere_sec=100 - 3600),
                                           "previous sphere cloud is stamped -3500.000 s, the previous keypoint cloud "
                                           "100.000 s: more than half a time step (0.05 s) apart"),
        "previous keypoints in another frame": (restamped(100, 0, frame="camera", sphere_frame="world"),
                                                "previous keypoint cloud is in frame 'camera', the keypoints in "
                                                "'world'"),
    }  # fmt: skip


@pytest.mark.dds
def test_clouds_of_one_instant_and_stamps_that_fit_the_output(service_client):
    from std_msgs.msg import Header

    old_spheres = request()
    old_spheres.spheres.header = Header(frame_id="world")
    old_spheres.spheres.header.stamp.sec = 100 - 3600
    response = service_client.call(old_spheres)
    assert not response.success and "sphere cloud is stamped -3500.000 s, the keypoint cloud 100.000 s" in (
        response.message
    ), response.message
    late = request(steps=10)
    for cloud in (late.keypoints, late.spheres):
        cloud.header.stamp.sec, cloud.header.stamp.nanosec = 2**31 - 1, 500_000_000
    response = service_client.call(late)
    assert not response.success and "past 2147483647 s, which builtin_interfaces/Time cannot hold" in (
        response.message
    ), response.message
    assert service_client.call(request()).success


@pytest.mark.dds
def test_a_history_bundle_takes_the_previous_clouds_by_stamp(history_client, history_node):
    from bag_dynamics_predictor.rollout_adapter import pose_array_points, rollout_arrays

    client = history_client
    assert "only one keypoints cloud received yet" in refused_action(client, history_node, *clouds(nanosec=100_000_000))

    def publish_pair_until_received():
        for nanosec, shift in ((0, -0.004), (100_000_000, 0.0)):
            kp, sp = clouds(nanosec=nanosec, shift=shift)
            client.keypoints_pub.publish(kp)
            client.spheres_pub.publish(sp)
        client.spin_until(lambda: False, timeout=0.1)
        client.action_pub.publish(action())
        return client.spin_until(lambda: bool(client.rollouts), timeout=1.0)

    assert client.spin_until(publish_pair_until_received, timeout=30)
    # The same scene asked of the service with the 0.1 s earlier clouds gives the same rollout.
    asked = request()
    asked.keypoints, asked.spheres = clouds(nanosec=100_000_000)
    asked.previous_keypoints, asked.previous_spheres = clouds(shift=-0.004)
    asked.steps, asked.mode = 10, 3
    response = client.call(asked)
    assert response.success, response.message
    topic = client.rollouts[-1]
    np.testing.assert_allclose(pose_array_points(topic.keypoints[-1]), rollout_arrays(response.rollout)[0][-1],
                               atol=1e-6)  # fmt: skip


@pytest.mark.dds
def test_topic_refusals_are_counted_and_name_the_reason(processes, ros_domain, bundle, rclpy_context):
    node = start_node(processes, f"bundle_path:={bundle}", "max_input_age:=0.5", "frame_id:=world")
    wait_for_line(node, "loaded bundle", timeout=60)
    client = Client(rclpy_context)
    try:
        kp, sp = clouds()
        client.keypoints_pub.publish(kp)
        client.spheres_pub.publish(sp)
        client.spin_until(lambda: False, timeout=0.3)
        client.action_pub.publish(action(points=1))
        assert "an action needs at least 2 positions" in wait_for_line(node, "ignored action", timeout=20)[-1]
        # Warnings are throttled to one per 5 s; the clouds are older than max_input_age by then.
        client.spin_until(lambda: False, timeout=5.2)
        client.action_pub.publish(action())
        line = wait_for_line(node, "ignored action", timeout=20)[-1]
        assert "the latest keypoints cloud is" in line and "s old (max_input_age 0.5)" in line
        assert "(2 bad so far)" in line
        client.spin_until(lambda: False, timeout=5.0)
        other_kp, other_sp = clouds(frame="camera")
        client.keypoints_pub.publish(other_kp)
        client.spheres_pub.publish(other_sp)
        client.spin_until(lambda: False, timeout=0.2)
        camera = action(frame="camera")
        client.action_pub.publish(camera)
        line = wait_for_line(node, "ignored action", timeout=20)[-1]
        assert "clouds are in frame 'camera': parameter frame_id is 'world'" in line
        assert not client.rollouts
    finally:
        client.close()


@pytest.mark.dds
@pytest.mark.parametrize(
    ("param", "message"),
    [
        ("mode:=sideways", "parameter mode is 'sideways'; allowed: auto, one-stage, two-stage, mixed-horizon"),
        ("sensor_qos:=loud", "parameter sensor_qos is 'loud'; allowed: sensor_data, reliable"),
        ("device:=tpu", "parameter device is 'tpu'; allowed: cpu, cuda"),
        # Out of a declared range or of the wrong type: rclpy refuses at declaration, in one line too.
        ("max_steps:=0", "Parameter max_steps out of range. Min: 1, Max: 1000, value: 0"),
        ("task:=abc", "Trying to set parameter 'task' to 'abc' of type 'STRING', expecting type 'INTEGER'"),
        # tf2_ros has no wheel: asked for, the node must stop rather than predict in a wrong frame.
        pytest.param(
            "use_tf2:=true",
            "use_tf2 is true but tf2_ros cannot be imported",
            marks=pytest.mark.skipif(importlib.util.find_spec("tf2_ros") is not None, reason="tf2_ros is here"),
        ),
    ],
)
def test_refuses_to_start_with_a_bad_parameter(processes, ros_domain, bundle, param, message):
    process = start_node(processes, f"bundle_path:={bundle}", param)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 1 and "cannot start" in output and message in output
    assert "Traceback" not in output


@pytest.mark.dds
def test_mode_auto_serves_the_bundles_choice(processes, ros_domain, rclpy_context, tmp_path):
    """The default mode parameter (auto) serves the mode the bundle's manifest chose on validation;
    a request's own mode and an explicit parameter still win."""
    bundle = make_bundle(tmp_path / "one_stage", serving_mode="one-stage")
    process = start_node(processes, f"bundle_path:={bundle}", "max_steps:=20", namespace="/auto")
    lines = wait_for_line(process, "loaded bundle", timeout=60)
    assert "mode auto (one-stage)" in lines[-1], lines[-1]
    client = Client(rclpy_context, "/auto")
    try:
        response = client.call(request(steps=5, mode=0))
        assert response.success and response.message == "predicted 5 steps (one-stage)", response.message
        assert response.rollout.mode == 1
        response = client.call(request(steps=5, mode=3))
        assert response.success and response.rollout.mode == 3
        assert client.set_parameter("mode", "two-stage").successful
        assert client.call(request(steps=5, mode=0)).rollout.mode == 2
        assert client.set_parameter("mode", "auto").successful
        assert client.call(request(steps=5, mode=0)).rollout.mode == 1
        assert not client.set_parameter("mode", "best").successful
    finally:
        client.close()


@pytest.mark.dds
def test_queue_depths_are_qos_overrides(processes, ros_domain, bundle, rclpy_context):
    """rclpy's qos_overrides parameters set the subscriptions' depth (QoSOverridingOptions)."""
    from rcl_interfaces.srv import GetParameters

    process = start_node(processes, f"bundle_path:={bundle}", "qos_overrides./qos/action.subscription.depth:=500",
                         namespace="/qos")  # fmt: skip
    wait_for_line(process, "loaded bundle", timeout=60)
    client = Client(rclpy_context, "/qos")
    getter = client.node.create_client(GetParameters, "/qos/bag_dynamics_predictor/get_parameters")
    try:
        assert getter.wait_for_service(timeout_sec=20)
        names = ["qos_overrides./qos/action.subscription.depth", "qos_overrides./qos/keypoints.subscription.depth"]
        future = getter.call_async(GetParameters.Request(names=names))
        assert client.spin_until(future.done)
        action_depth, keypoint_depth = (v.integer_value for v in future.result().values)
        assert action_depth == 500 and keypoint_depth == 5  # the sensor-data profile's depth, overridable
        assert client.call(request()).success
    finally:
        client.node.destroy_client(getter)
        client.close()

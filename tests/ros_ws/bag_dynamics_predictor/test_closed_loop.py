"""A closed loop over real DDS: bag_world (real MuJoCo, coarse mesh), the
predictor node (a small untrained bundle of that mesh) and the planner (pushes, and openings),
all on the world's simulated clock; the planner decides, the world executes,
the planner replans from what the world shows."""

from __future__ import annotations

import itertools
import re
import threading
import time

import numpy as np
import pytest
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import SimSettings
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.sim.pushes import aim_push
from bag_dynamics_training.tasks import task
from support import ROOT, mesh_bundle, wait_for_line

# Several busy processes, or answers timed under load: one such module's tests at a time (tests/conftest.py).
pytestmark = pytest.mark.serial

BIN = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor"
NAMESPACE = "/closed_loop_test"
SPACING, SEED, HORIZON, REPLAN = 0.03, 3, 10, 5


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The world's start scene, a goal shape (where an aimed push takes the bag) and a bundle of its mesh."""
    folder = tmp_path_factory.mktemp("closed_loop")
    world = LiveWorld(task(1), SimSettings(shape=BagShape(spacing=SPACING)), SEED)
    outside = [(p[:2], float(r)) for p, r in zip(world.frame.spheres, world.frame.sphere_radii, strict=True)]
    push = aim_push(np.random.default_rng(1), outside, world.effector_radius, 2.0)
    path = push.positions(20)
    world.place(path[0])
    for target in path[1:]:
        world.step(target)
    np.save(folder / "goal.npy", world.frame.keypoints)
    return {"goal": folder / "goal.npy", "bundle": mesh_bundle(folder / "bundle", world.spec),
            "radius": world.effector_radius}  # fmt: skip


def _start(processes, executable: str, *params: str):
    args = [str(BIN / executable), "--ros-args", "-r", f"__ns:={NAMESPACE}"]
    for p in params:
        args += ["-p", p]
    return processes.start(args)


def _world_predictor_and_observer(processes, rclpy_context, task_index: int, bundle):
    """Start bag_world and the predictor node on the world's clock; return an observer node and its executor."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    world = _start(processes, "bag_world", f"task:={task_index}", f"spacing:={SPACING}", f"seed:={SEED}")
    wait_for_line(world, "publishing", timeout=90)
    predictor = _start(processes, "predictor_node", f"bundle_path:={bundle}", "use_sim_time:=true",
                       "max_steps:=20", "max_input_age:=5.0")  # fmt: skip
    wait_for_line(predictor, "loaded bundle", timeout=90)
    node = rclpy.create_node(f"closed_loop_observer_{task_index}", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    return node, executor


def test_the_planner_decides_the_world_executes_and_the_planner_replans(scene, processes, ros_domain, rclpy_context):
    from bag_dynamics_msgs.msg import Action
    from geometry_msgs.msg import PoseArray

    node, executor = _world_predictor_and_observer(processes, rclpy_context, 1, scene["bundle"])
    actions: list = []
    node.create_subscription(Action, f"{NAMESPACE}/action", actions.append, 10)
    planned: list = []
    goals: list = []
    node.create_subscription(PoseArray, f"{NAMESPACE}/planned_keypoints", planned.append, 10)
    node.create_subscription(PoseArray, f"{NAMESPACE}/goal_keypoints", goals.append, 10)
    # Two CEM iterations of four candidates per decision: two predict_rollouts calls each.
    planner = _start(processes, "planner_node", f"goal_path:={scene['goal']}", "candidates:=4", "cem_iterations:=2",
                     f"horizon:={HORIZON}", f"replan_every:={REPLAN}", f"effector_radius:={scene['radius']}",
                     "use_sim_time:=true")  # fmt: skip
    try:
        decisions = wait_for_line(planner, "decision 3 (", timeout=120)
        deadline = time.monotonic() + 10
        while min(len(actions), len(planned), len(goals)) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert any(re.search(r"decision 1 \(clouds of \d+\.\d{9} s\): the best of 8 candidates \(2 iteration\(s\)\), "
                         "predicted cost", line) for line in decisions)  # fmt: skip
    assert len(actions) >= 3, f"the planner published {len(actions)} actions"
    first, second = actions[0], actions[1]
    assert len(first.positions) == HORIZON + 1 and first.controlled_object == Action.CONTROLLED_SPHERE_EFFECTOR
    # The predictions came from the clouds the world published: stamped on its clock, REPLAN frames apart or more.
    stamps = [a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 for a in actions[:3]]
    assert stamps[0] > 0 and all(b - a >= REPLAN * 0.1 - 1e-6 for a, b in itertools.pairwise(stamps))
    # A replan continues from where the chosen push has brought the effector by the replan's frame: the world
    # follows an action from its stamp (the clouds it was planned from), and holds its last position after it.
    start = np.array([[p.x, p.y, p.z] for p in second.positions[:1]])[0]
    along = np.array([[p.x, p.y, p.z] for p in first.positions])
    np.testing.assert_allclose(start, along[min(round((stamps[1] - stamps[0]) / 0.1), HORIZON)], atol=1e-6)
    # For a viewer, each decision's predicted final shape and the goal, stamped with its clouds (the
    # decision's action's stamp): the planned shape is one a logged decision cost was computed from.
    # (The observer may miss a decision's first messages while DDS matches: pair by stamp, not by order.)
    goal = np.load(scene["goal"])
    stamped = {(a.header.stamp.sec, a.header.stamp.nanosec) for a in actions}
    for shown in (planned[0], goals[0]):
        assert (shown.header.stamp.sec, shown.header.stamp.nanosec) in stamped and shown.header.frame_id == "world"
        assert len(shown.poses) == len(goal)
    np.testing.assert_allclose([[q.position.x, q.position.y, q.position.z] for q in goals[0].poses], goal, atol=1e-6)
    logged = {line.split("(clouds of ")[1].split(" s)")[0]: float(line.split("predicted cost ")[1].split(" mm")[0])
              for line in decisions if "predicted cost" in line}  # fmt: skip
    paired = [p for p in planned if f"{p.header.stamp.sec}.{p.header.stamp.nanosec:09d}" in logged]
    assert paired, (logged, [p.header.stamp for p in planned])
    for shape in paired:
        final = np.array([[q.position.x, q.position.y, q.position.z] for q in shape.poses])
        cost = logged[f"{shape.header.stamp.sec}.{shape.header.stamp.nanosec:09d}"]
        assert np.linalg.norm(final - goal, axis=1).mean() * 1000 == pytest.approx(cost, abs=0.051)


@pytest.fixture(scope="module")
def opening(tmp_path_factory):
    """Task 7's start scene, a goal shape (where an opening of the left handle takes the bag) and a bundle."""
    from bag_dynamics_predictor.planner_actions import OpeningChoices, Seen
    from bag_dynamics_training.clouds import Spheres
    from bag_dynamics_training.sim.openings import Opening

    folder = tmp_path_factory.mktemp("closed_loop_opening")
    world = LiveWorld(task(7), SimSettings(shape=BagShape(spacing=SPACING)), SEED)
    f = world.frame
    base = OpeningChoices.handle_line(Seen(f.keypoints, f.grasped, Spheres(f.spheres, f.sphere_radii), f.controlled))
    for target in Opening(f.controlled.astype(np.float64), base, 0.1, 0.06, 2.0).positions(20)[1:]:
        world.step(target)
    np.save(folder / "goal.npy", world.frame.keypoints)
    return {"goal": folder / "goal.npy", "bundle": mesh_bundle(folder / "bundle", world.spec, 7)}


def test_an_opening_is_planned_from_where_the_world_says_the_handle_is(opening, processes, ros_domain,
                                                                       rclpy_context):  # fmt: skip
    from bag_dynamics_msgs.msg import Action
    from geometry_msgs.msg import PointStamped

    node, executor = _world_predictor_and_observer(processes, rclpy_context, 7, opening["bundle"])
    actions: list = []
    handle: dict = {}  # stamp -> where the world showed the handle
    node.create_subscription(Action, f"{NAMESPACE}/action", actions.append, 10)
    node.create_subscription(PointStamped, f"{NAMESPACE}/controlled",
                             lambda m: handle.update({(m.header.stamp.sec, m.header.stamp.nanosec):
                                                      np.array([m.point.x, m.point.y, m.point.z])}), 50)  # fmt: skip
    spinning = threading.Thread(target=executor.spin, daemon=True)  # the handle's frames, while the planner plans
    spinning.start()
    planner = _start(processes, "planner_node", f"goal_path:={opening['goal']}", "task:=7", "candidates:=4",
                     "cem_iterations:=2", f"horizon:={HORIZON}", f"replan_every:={REPLAN}",
                     "use_sim_time:=true")  # fmt: skip
    try:
        lines = wait_for_line(planner, "decision 2 (", timeout=120)
        deadline = time.monotonic() + 10
        while len(actions) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        # Under load the second decision may come before the world has taken the first opening (one that took
        # longer than REPLAN frames is due as soon as it is made): its execution shows in the world's frames.
        deadline = time.monotonic() + 20
        while actions and _moved(handle, actions[0]) is None and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        executor.shutdown()
        spinning.join(timeout=10)
        node.destroy_node()
    assert any("planning 4 openings x 10 steps" in line for line in lines), lines
    assert len(actions) >= 2, f"the planner published {len(actions)} actions"
    first, second = actions[0], actions[1]
    assert first.controlled_object == second.controlled_object == Action.CONTROLLED_LEFT_HANDLE
    # Each decision starts where the world showed the handle with the decision's clouds.
    checked = 0
    for action in actions:
        stamp = (action.header.stamp.sec, action.header.stamp.nanosec)
        if stamp in handle:  # the observer may miss the first frames while DDS matches
            start = [action.positions[0].x, action.positions[0].y, action.positions[0].z]
            np.testing.assert_allclose(start, handle[stamp], atol=1e-6)
            checked += 1
    assert checked, "no decision's frame reached the observer"
    # The world executed the first opening: after the first decision's frame the handle left its start along
    # the opening's line, by at least a step.
    along = np.array([[p.x, p.y, p.z] for p in first.positions])
    step = np.linalg.norm(along[1] - along[0])
    moved = _moved(handle, first)
    assert moved is not None, f"the handle did not move by a step from {along[0]} in {len(handle)} frames"
    direction = (along[-1] - along[0]) / np.linalg.norm(along[-1] - along[0])
    progress = float(np.dot(moved - along[0], direction))
    off_line = np.linalg.norm(moved - along[0] - progress * direction)
    assert progress >= step * (1 - 1e-3) and off_line < 0.25 * progress, (progress, off_line, step)
    # At the dataset's speeds: 4-10 cm over a 6 s episode.
    assert 0.04 / 60 - 1e-9 <= step <= 0.1 / 60 + 1e-9


def _moved(handle: dict, action) -> np.ndarray | None:
    """Where the world first showed the handle a step or more from ``action``'s start, in a frame stamped
    after the action's; None before it did. ``handle``: stamp -> position, filled as frames come."""
    start = np.array([action.positions[0].x, action.positions[0].y, action.positions[0].z])
    second = np.array([action.positions[1].x, action.positions[1].y, action.positions[1].z])
    step = np.linalg.norm(second - start)
    after = (action.header.stamp.sec, action.header.stamp.nanosec)
    for stamp, position in sorted(list(handle.items())):  # a copy: the observer's thread adds frames
        if stamp > after and np.linalg.norm(position - start) >= step * (1 - 1e-3):
            return position
    return None


class DroppedError(Exception):
    """The test server's way to leave a call unanswered, as DDS does when it loses one."""


def test_the_planner_asks_again_when_a_call_is_never_answered(scene, processes, ros_domain, rclpy_context):
    import rclpy
    from bag_dynamics_msgs.srv import PredictRollouts
    from rclpy.executors import SingleThreadedExecutor

    world = _start(processes, "bag_world", "task:=1", f"spacing:={SPACING}", f"seed:={SEED}")
    wait_for_line(world, "publishing", timeout=90)
    node = rclpy.create_node("silent_predictor", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    calls = []

    def answer(request, response):
        calls.append(time.monotonic())
        if len(calls) == 1:
            raise DroppedError  # never answered
        response.success, response.message = False, "refused by the test"
        return response

    node.create_service(PredictRollouts, f"{NAMESPACE}/predict_rollouts", answer)
    planner = _start(processes, "planner_node", f"goal_path:={scene['goal']}", "candidates:=2", "call_timeout:=2.0",
                     f"horizon:={HORIZON}", f"effector_radius:={scene['radius']}", "use_sim_time:=true")  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while len(calls) < 2 and time.monotonic() < deadline:
            try:
                executor.spin_once(timeout_sec=0.05)
            except DroppedError:
                pass
        lines = wait_for_line(planner, "no plan: refused by the test", timeout=30)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert len(calls) >= 2 and calls[1] - calls[0] >= 2.0, calls
    assert any("predict_rollouts did not answer in 2 s (1 unanswered so far)" in line for line in lines), lines

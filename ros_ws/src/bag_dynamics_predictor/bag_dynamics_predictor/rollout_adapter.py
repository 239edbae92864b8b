# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Messages -> arrays -> the bundle's scripted predictor -> messages.

Everything the node does with a request, without the node: checking clouds
and actions against the bundle, running the TorchScript predictor, and
building the ``Rollout`` message. Every bad input raises :class:`RequestError`
whose message says what is wrong; nothing here keeps state between calls.
"""

from __future__ import annotations

import array
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from bag_dynamics_msgs.msg import Action, Rollout
from bag_dynamics_training.bags.read import stamp_ns
from bag_dynamics_training.bags.schema import HANDLE_RADIUS
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.model.bundle import Bundle
from bag_dynamics_training.model.candidates import rollout_candidates
from bag_dynamics_training.model.predictor import MODES
from bag_dynamics_training.scene import SceneState
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from bag_dynamics_predictor.limits import STEP_TOLERANCE, Limits, RequestError
from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres, num_points

__all__ = ["Clouds", "RequestError", "RolloutAdapter", "Scene", "pose_array", "pose_array_points", "rollout_arrays"]

MODE_NAMES = {value: name for name, value in MODES.items()}
# Candidates are rolled out a chunk at a time, sized by the last chunk's pace to take about CHUNK_SECONDS,
# so a cancellation waits about that long however loaded the machine is; at most CHUNK_SCENE_STEPS
# scene-steps (candidates x steps): a radius graph's passes gain nothing from batches beyond about 16 scenes.
CHUNK_SECONDS = 0.25
CHUNK_SCENE_STEPS = 960
# A scene's clouds: keypoints, spheres, and (for a history bundle) the previous keypoints and spheres.
Clouds = tuple[PointCloud2, PointCloud2, PointCloud2 | None, PointCloud2 | None]
MAX_STAMP_SECONDS = 2**31 - 1  # builtin_interfaces/Time.sec is int32
# Relative: a client's 0.1 may reach us as 0.1 + 1e-9 after a float32 detour, never as 0.05 or 0.2.
TIME_STEP_TOLERANCE = 1e-3
CONTROLLED = {"sphere_effector": Action.CONTROLLED_SPHERE_EFFECTOR, "left_handle": Action.CONTROLLED_LEFT_HANDLE,
              "right_handle": Action.CONTROLLED_RIGHT_HANDLE}  # fmt: skip


@dataclass(frozen=True)
class Scene:
    """One input state, checked against the bundle, in ``header.frame_id`` at ``header.stamp``."""

    header: Header
    state: SceneState


class RolloutAdapter:
    def __init__(self, bundle: Bundle, device: str = "cpu", limits: Limits | None = None) -> None:
        self.bundle = bundle
        self.limits = limits or Limits()
        self.device = torch.device(device)
        self.predictor = bundle.predictor
        self.num_keypoints = bundle.spec.num_keypoints
        self.connectivity = bundle.connectivity.to(self.device)
        self.controlled = CONTROLLED[bundle.manifest["task"]["controlled"]]

    @property
    def needs_history(self) -> bool:
        return self.bundle.needs_history

    @property
    def default_mode(self) -> int:
        """Return the mode the bundle serves by default (``mode: auto``)."""
        return MODES[self.bundle.serving_mode]

    def check_time_step(self, time_step: float) -> None:
        """
        Refuse an action whose steps are not the bundle's.

        The models predict one step of the training data's frame period,
        whatever is asked.
        """
        expected = self.bundle.time_step
        if not math.isclose(time_step, expected, rel_tol=TIME_STEP_TOLERANCE):
            raise RequestError(
                f"action time_step is {time_step:g} s, the bundle's models predict steps of {expected:g} s "
                "(its manifest's time_step): resample the plan to that step"
            )

    def scene(
        self,
        keypoints: PointCloud2,
        spheres: PointCloud2,
        previous_keypoints: PointCloud2 | None = None,
        previous_spheres: PointCloud2 | None = None,
    ) -> Scene:
        """
        Check the clouds and return the scene.

        The previous clouds are required by a history bundle and ignored (the
        current state stands in) by a single-frame one.
        """
        current = self._state(keypoints, spheres, "")
        self._check_together(keypoints, spheres, "")
        if not self.needs_history:
            return Scene(keypoints.header, SceneState.at_rest(*current))
        if previous_keypoints is None or previous_keypoints.width * previous_keypoints.height == 0:
            raise RequestError(
                "this bundle uses motion history: it needs the previous keypoint and sphere clouds "
                "(the state one action time_step earlier; for a scene at rest, the current clouds again)"
            )
        assert previous_spheres is not None
        # The previous keypoints' frame first: a mismatch there is theirs, not the previous spheres'.
        if previous_keypoints.header.frame_id != keypoints.header.frame_id:
            raise RequestError(f"previous keypoint cloud is in frame '{previous_keypoints.header.frame_id}', "
                               f"the keypoints in '{keypoints.header.frame_id}'")  # fmt: skip
        previous = self._state(previous_keypoints, previous_spheres, "previous ")
        self._check_together(previous_keypoints, previous_spheres, "previous ")
        if previous[2].shape != current[2].shape:
            raise RequestError(
                f"previous sphere cloud has {previous[2].shape[0]} spheres, the current one {current[2].shape[0]}"
            )
        if not np.array_equal(previous[3], current[3]):
            raise RequestError("previous sphere cloud's radii differ from the current one's: not the same spheres")
        self._check_one_step_before(previous_keypoints, keypoints, previous, current)
        return Scene(keypoints.header, SceneState(*current, previous[0], previous[2]))

    def _check_together(self, keypoints: PointCloud2, spheres: PointCloud2, which: str) -> None:
        """Refuse a keypoint and a sphere cloud stamped more than half a time step apart (one instant)."""
        if spheres.width * spheres.height == 0:
            return
        gap = abs(stamp_ns(spheres) - stamp_ns(keypoints)) / 1e9
        if gap > STEP_TOLERANCE * self.bundle.time_step:
            raise RequestError(
                f"{which}sphere cloud is stamped {stamp_ns(spheres) / 1e9:.3f} s, the {which}keypoint cloud "
                f"{stamp_ns(keypoints) / 1e9:.3f} s: more than half a time step "
                f"({STEP_TOLERANCE * self.bundle.time_step:g} s) apart"
            )

    def _check_one_step_before(
        self, previous_cloud: PointCloud2, current_cloud: PointCloud2, previous: tuple, current: tuple
    ) -> None:
        """Refuse a previous state not one time step before the current one (or the current one again, at rest)."""
        step = self.bundle.time_step
        before = (stamp_ns(current_cloud) - stamp_ns(previous_cloud)) / 1e9
        at_rest = before == 0 and all(np.array_equal(a, b) for a, b in zip(previous, current, strict=True))
        if at_rest or abs(before - step) <= STEP_TOLERANCE * step:
            return
        raise RequestError(
            f"previous keypoint cloud is stamped {before:.3f} s before the current one; it must be one time step "
            f"({step:g} s, within {STEP_TOLERANCE * step:g} s) before it, or the current clouds again for a "
            "scene at rest"
        )

    def _state(
        self, keypoints: PointCloud2, spheres: PointCloud2, which: str
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        self.limits.sphere_count(num_points(spheres), f"{which}sphere cloud")
        try:
            kp = cloud_to_keypoints(keypoints)
            sp = cloud_to_spheres(spheres)
        except BagDynamicsError as error:
            raise RequestError(f"{which}{error}") from error
        self.limits.positions(kp.positions, f"{which}keypoint cloud's points")
        self.limits.positions(sp.positions, f"{which}sphere cloud's points")
        self.limits.radii(sp.radii, f"{which}sphere cloud's radius")
        if kp.positions.shape[0] != self.num_keypoints:
            raise RequestError(
                f"{which}keypoint cloud has {kp.positions.shape[0]} points, the bundle's task has {self.num_keypoints}"
            )
        if not keypoints.header.frame_id:
            raise RequestError(f"{which}keypoint cloud has an empty header.frame_id")
        if spheres.width * spheres.height and spheres.header.frame_id != keypoints.header.frame_id:
            raise RequestError(
                f"{which}sphere cloud is in frame '{spheres.header.frame_id}', "
                f"the keypoints in '{keypoints.header.frame_id}'"
            )
        return kp.positions, kp.grasped, sp.positions, sp.radii

    def trajectory(self, action: Action, steps: int, frame_id: str) -> np.ndarray:
        """Return the action's first ``steps + 1`` planned positions, float32 (steps + 1, 3)."""
        if action.header.frame_id != frame_id:
            raise RequestError(f"action is in frame '{action.header.frame_id}', the clouds in '{frame_id}'")
        if action.controlled_object != self.controlled:
            raise RequestError(
                f"action controls object {action.controlled_object}, the bundle's task controls {self.controlled}"
            )
        if len(action.positions) < steps + 1:
            raise RequestError(
                f"a {steps}-step rollout needs {steps + 1} action positions, got {len(action.positions)}"
            )
        self.limits.time_step(action.time_step)
        self.check_time_step(action.time_step)
        self.limits.radius(action.radius)
        # float64 first: a float32 cast would turn 1e300 into inf and hide the value from the message.
        points = np.array([[p.x, p.y, p.z] for p in action.positions[: steps + 1]], dtype=np.float64)
        self.limits.positions(points, "action positions")
        return points.astype(np.float32)

    def predict(
        self, scene: Scene, trajectories: np.ndarray, radii: np.ndarray, steps: int, mode: int,
        check: Callable[[], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """
        Roll one scene out under N candidate trajectories, a chunk at a time.

        ``trajectories`` float32 (N, steps + 1, 3) and ``radii`` (N,) (0: a
        handle's grasp) from :meth:`trajectory`; returns (keypoints
        (N, T, K, 3), spheres (N, T, M, 3)). ``check`` runs before each
        chunk and raises to stop the prediction (cancellation).
        """
        if mode not in MODE_NAMES:
            raise RequestError(f"unknown mode {mode}: modes are " + ", ".join(f"{v} ({k})" for k, v in MODES.items()))
        if trajectories.ndim != 3 or trajectories.shape[1:] != (steps + 1, 3) or radii.shape != trajectories.shape[:1]:
            raise RequestError(f"trajectories must be (N, {steps + 1}, 3) with N radii, "
                               f"got {trajectories.shape} and {radii.shape}")  # fmt: skip
        action_radii = np.where(radii > 0, radii, HANDLE_RADIUS)
        return rollout_candidates(self.predictor, self.connectivity, mode, steps, scene.state, trajectories,
                                  action_radii, self.device, chunk=max(1, CHUNK_SCENE_STEPS // steps), check=check,
                                  chunk_seconds=CHUNK_SECONDS)  # fmt: skip

    def predict_actions(
        self,
        clouds: Clouds,
        actions: list[Action],
        steps: int,
        mode: int,
        *,
        frame_id: str = "",
        stamp_tolerance: float = math.inf,
        batch: bool = False,
        check: Callable[[], None] | None = None,
        into: Callable[[Clouds, list[Action], str], tuple[Clouds, list[Action]]] | None = None,
        poses: bool = True,
    ) -> tuple[list[Rollout], np.ndarray, np.ndarray, np.ndarray]:
        """
        Predict one scene, (keypoints, spheres, previous keypoints, previous spheres), under N actions.

        Returns (rollouts, keypoints (N, T, K, 3), spheres (N, T, M, 3),
        radii (M,)). ``frame_id``: the z-up frame the clouds must be in
        (empty: the bundle's); an action stamped (non-zero) more than ``stamp_tolerance`` s
        from its clouds is refused; with ``batch``, refusals name the
        candidate (``actions[i]: ...``); ``into`` (frames.Tf2Frames.into) moves inputs in other
        frames into that frame first; ``poses`` false leaves the rollouts' PoseArrays empty
        (their flat position arrays hold the prediction: a service answer without ``include_poses``).
        """
        expected = frame_id or self.bundle.frame
        if into is not None:
            clouds, actions = into(clouds, actions, expected)
        keypoints = clouds[0]
        scene = self.scene(*clouds)
        if scene.header.frame_id != expected:
            why = (f"parameter frame_id is '{frame_id}'" if frame_id else
                   f"the bundle's models predict in its z-up frame '{expected}' (parameter frame_id names another "
                   "z-up frame of yours)")  # fmt: skip
            raise RequestError(f"clouds are in frame '{scene.header.frame_id}': {why}")
        trajectories = []
        for i, action in enumerate(actions):
            try:
                if (action.header.stamp.sec or action.header.stamp.nanosec) and abs(
                    stamp_ns(action) - stamp_ns(keypoints)
                ) > stamp_tolerance * 1e9:
                    raise RequestError(
                        f"action is stamped {stamp_ns(action) / 1e9:.3f} s, its clouds "
                        f"{stamp_ns(keypoints) / 1e9:.3f} s: more than stamp_tolerance {stamp_tolerance} s apart"
                    )
                trajectories.append(self.trajectory(action, steps, scene.header.frame_id))
            except RequestError as error:
                if batch:
                    raise RequestError(f"actions[{i}]: {error}") from error
                raise
        radii = np.array([a.radius for a in actions], dtype=np.float32)
        kp, sp = self.predict(scene, np.stack(trajectories), radii, steps, mode, check=check)
        rollouts = [
            self.rollout_message(scene, kp[i], sp[i], mode, a.time_step, poses=poses) for i, a in enumerate(actions)
        ]
        return rollouts, kp, sp, scene.state.sphere_radii

    def rollout_message(
        self, scene: Scene, keypoints: np.ndarray, spheres: np.ndarray, mode: int, time_step: float,
        poses: bool = True,
    ) -> Rollout:  # fmt: skip
        """
        Return the ``Rollout`` of keypoints (T, K, 3) and spheres (T, M, 3).

        Its flat arrays are always filled; ``poses`` false leaves the
        PoseArrays empty (a service answer without ``include_poses``).
        """
        steps, num_keypoints, num_spheres = keypoints.shape[0], keypoints.shape[1], spheres.shape[1]
        start = stamp_ns(scene)
        last = start + round(steps * time_step * 1e9)
        if last // 1_000_000_000 > MAX_STAMP_SECONDS:
            raise RequestError(f"the input is stamped {start / 1e9:.3f} s: the rollout's last step would be stamped "
                               f"past {MAX_STAMP_SECONDS} s, which builtin_interfaces/Time cannot hold")  # fmt: skip
        rollout = Rollout(header=scene.header, mode=mode, time_step=float(time_step), steps=steps,
                          num_keypoints=num_keypoints, num_spheres=num_spheres,
                          keypoint_positions=float32_array(keypoints),
                          sphere_positions=float32_array(spheres))  # fmt: skip
        if not poses:
            return rollout
        for k in range(steps):
            stamp = start + round((k + 1) * time_step * 1e9)
            header = Header(frame_id=scene.header.frame_id)
            header.stamp.sec, header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            rollout.keypoints.append(pose_array(keypoints[k], header))
            rollout.spheres.append(pose_array(spheres[k], header))
        return rollout


def float32_array(values: np.ndarray) -> array.array:
    """Return ``values`` flattened as the ``array('f')`` a float32[] field holds (one copy, no per-float work)."""
    flat = array.array("f")
    flat.frombytes(np.ascontiguousarray(values, dtype=np.float32).tobytes())
    return flat


def rollout_arrays(rollout: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """
    Return a ``Rollout``'s keypoints (T, K, 3) and spheres (T, M, 3), float32, from its flat arrays.

    Raises :class:`RequestError` when the arrays do not hold ``steps`` x
    ``num_keypoints`` / ``num_spheres`` x 3 values (a message not made by
    the node, or cut short).
    """
    shapes = {"keypoint_positions": (rollout.steps, rollout.num_keypoints, 3),
              "sphere_positions": (rollout.steps, rollout.num_spheres, 3)}  # fmt: skip
    out = []
    for field, shape in shapes.items():
        values = np.asarray(getattr(rollout, field), dtype=np.float32)
        if values.size != math.prod(shape):
            raise RequestError(f"Rollout.{field} holds {values.size} values, steps x num_{field.split('_')[0]}s "
                               f"x 3 = {' x '.join(map(str, shape))} needs {math.prod(shape)}")  # fmt: skip
        out.append(values.reshape(shape))
    return out[0], out[1]


def pose_array(points: np.ndarray, header: Header) -> PoseArray:
    poses = PoseArray(header=header)
    for x, y, z in points.tolist():  # tolist(): plain floats (rclpy serialises numpy float32 as garbage)
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        poses.poses.append(pose)
    return poses


def pose_array_points(poses: PoseArray) -> np.ndarray:
    """Return the positions of a ``PoseArray``, float32 (N, 3): the inverse of :func:`pose_array`."""
    return np.array([[p.position.x, p.position.y, p.position.z] for p in poses.poses], np.float32).reshape(-1, 3)

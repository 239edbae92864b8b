# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The predictor: one- and two-stage steps and T-step rollouts in three modes.

It holds the APM and PPM of horizons 1 and 5 and is exported as one
TorchScript module, the only thing the ROS node calls. Modes (the values of
``bag_dynamics_msgs/Rollout`` MODE_*):

* ONE_STAGE (1): PPM h=1 chained step by step;
* TWO_STAGE (2): APM + PPM h=1 chained: PPM positions are applied only to the
  nodes APM classifies as moving, the others keep their positions;
* MIXED_HORIZON (3): two-stage h=5 chained to the anchors (frames 5, 10, ...),
  two-stage h=1 from the last anchor for the frames between. The h=5 step
  and the first h=1 step from an anchor start from one state, so they share
  their graph (but for its globals: each horizon's action): where the four
  nets stack, the two steps run as one stacked pass (``anchor_kind``).

A rollout takes the controlled object's planned positions ``trajectory``
(B, >= T + 1, 3): its position now and after each of the T steps, and the
state one step (0.1 s) before now (``previous_keypoints``,
``previous_spheres``: the current state again for a scene at rest). Each
step's motion history is the rollout's own previous prediction; an anchor of
the mixed-horizon rollout takes its history from the h=1 chain's last step
(the anchor minus that step's displacement).
Models without motion history ignore it. Grasped flags stay as given
(handles keep their state within a task).

The public methods take the scene's tensors positionally, in
:class:`~bag_dynamics_training.scene.SceneTensors` order (with ``trajectory``
for the action in rollouts): that is the calling convention every bundle
keeps. Inside, one :class:`SceneTensors` is passed.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from bag_dynamics_training.model.modules import ActivityModel, PositionModel, StaticGraph
from bag_dynamics_training.model.paired import PairedNet, can_pair, pair
from bag_dynamics_training.scene import SceneTensors

ONE_STAGE = 1
TWO_STAGE = 2
MIXED_HORIZON = 3
MODES = {"one-stage": ONE_STAGE, "two-stage": TWO_STAGE, "mixed-horizon": MIXED_HORIZON}
LONG_HORIZON = 5
# Chunks of at most this many scenes run a paired APM and PPM as one stacked pass (measured on task 3's
# bundle, 30-step mixed-horizon rollouts: 1.17x on one scene, 1.07x on 2, even at 4 to 8, 0.9x on 16,
# where the two models' separate GEMMs beat the batched ones).
PAIRED_SCENES = 2
# How an anchor's h=1 and h=5 steps run: apart (NO_ANCHOR_STACK), all four nets as one stack in the order
# apm1, ppm1, apm5, ppm5 (ANCHOR_QUAD; pair1 and pair5 are its halves), or the two APMs as one stack and the two
# PPMs as another (ANCHOR_BY_MODULE: an APM and a PPM of different widths, which do not pair).
NO_ANCHOR_STACK = 0
ANCHOR_QUAD = 1
ANCHOR_BY_MODULE = 2


class Predictor(nn.Module):
    def __init__(
        self,
        apm1: ActivityModel,
        ppm1: PositionModel,
        apm5: ActivityModel,
        ppm5: PositionModel,
        connectivity: Tensor,
        moving_threshold: float = 0.5,
        chunk: int = 4,
        moving_threshold_h5: float | None = None,
    ) -> None:
        super().__init__()
        self.apm1, self.ppm1, self.apm5, self.ppm5 = apm1, ppm1, apm5, ppm5
        # The keypoint spec's connectivity, for callers that do not pass their own.
        self.register_buffer("connectivity", connectivity.to(torch.bool))
        # APM decision thresholds per horizon (tuned on validation when exported).
        self.moving_threshold = float(moving_threshold)
        self.moving_threshold_h5 = float(moving_threshold if moving_threshold_h5 is None else moving_threshold_h5)
        self.motion_history = any(bool(m.motion_history) for m in (apm1, ppm1, apm5, ppm5))
        # A two-stage step builds one graph for its APM and PPM where both would build the same.
        self.shared_graph_h1 = apm1.builds_the_graph_of(ppm1)
        self.shared_graph_h5 = apm5.builds_the_graph_of(ppm5)
        # Unpaired until pair(): the APM and PPM of a horizon as one stacked pass (paired.py), and an anchor's
        # two steps' nets as one (anchor_a) or two (anchor_b too) stacks.
        self.pair1 = PairedNet.none()
        self.pair5 = PairedNet.none()
        self.anchor_a = PairedNet.none()
        self.anchor_b = PairedNet.none()
        self.anchor_kind = NO_ANCHOR_STACK
        self.anchor_quad = ANCHOR_QUAD
        self.paired_scenes = PAIRED_SCENES
        # Scenes are run in chunks of this many: a chunk's edge tensors stay in
        # cache, which made a batch of 32 about 1.7x cheaper per scene here.
        self.chunk = int(chunk)
        # TorchScript reads module attributes, not module-level globals.
        self.one_stage = ONE_STAGE
        self.two_stage = TWO_STAGE
        self.mixed_horizon = MIXED_HORIZON
        self.long_horizon = LONG_HORIZON

    def pair(self) -> Predictor:
        """Run each horizon's APM and PPM as one stacked pass where they share the graph and the
        architecture (:func:`~bag_dynamics_training.model.paired.can_pair`): half the ops of a
        two-stage step, the same outputs to float rounding; and where all four share the graph, a
        mixed-horizon anchor's h=1 and h=5 steps as one pass of four nets (or two of two: the APMs, the
        PPMs). Their parameters become views of the stacks (a saved predictor holds each weight once),
        so pair a predictor of its own modules, not of modules still being trained. Returns ``self``."""
        one_graph = self.shared_graph_h1 and self.shared_graph_h5 and self.ppm1.builds_the_graph_of(self.ppm5)
        if one_graph and all(can_pair(self.apm1, m) for m in (self.ppm1, self.apm5, self.ppm5)):
            self.anchor_a = pair(self.apm1, self.ppm1, self.apm5, self.ppm5)
            self.anchor_kind = ANCHOR_QUAD
            self.pair1, self.pair5 = self.anchor_a.sliced(0, 2), self.anchor_a.sliced(2, 4)
            return self
        if one_graph and can_pair(self.apm1, self.apm5) and can_pair(self.ppm1, self.ppm5):
            self.anchor_a, self.anchor_b = pair(self.apm1, self.apm5), pair(self.ppm1, self.ppm5)
            self.anchor_kind = ANCHOR_BY_MODULE
            return self
        if self.shared_graph_h1 and can_pair(self.apm1, self.ppm1):
            self.pair1 = pair(self.apm1, self.ppm1)
        if self.shared_graph_h5 and can_pair(self.apm5, self.ppm5):
            self.pair5 = pair(self.apm5, self.ppm5)
        return self

    @torch.jit.export
    def step(
        self,
        mode: int,
        horizon: int,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        action_start: Tensor,
        action_end: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """One prediction ``horizon`` (1 or 5) steps ahead, one- or two-stage."""
        scene = SceneTensors(
            keypoints, grasped, connectivity, spheres, sphere_radii, sphere_mask, action_start, action_end,
            action_radius, previous_keypoints, previous_spheres,
        )  # fmt: skip
        return self._step(mode, horizon, scene, self._static(horizon, scene))

    def _static(self, horizon: int, scene: SceneTensors) -> list[StaticGraph]:
        """The static graph of the PPM at ``horizon``, per chunk of ``scene`` (:meth:`_chunks`): what a rollout
        does not change, made once per call, not once per step."""
        statics: list[StaticGraph] = []
        for part in self._chunks(scene):
            if horizon == 1:
                statics.append(self.ppm1.static_graph(part))
            else:
                statics.append(self.ppm5.static_graph(part))
        return statics

    def _step(self, mode: int, horizon: int, scene: SceneTensors, static: list[StaticGraph]) -> tuple[Tensor, Tensor]:
        """``static``: the static graphs of the PPM at ``horizon`` for the scene's chunks (:meth:`_static`)."""
        if horizon != 1 and horizon != self.long_horizon:
            raise ValueError(f"horizon must be 1 or 5, got {horizon}")
        if mode == self.one_stage:
            return self._run_ppm(horizon, scene, static)
        if mode != self.two_stage:
            raise ValueError(f"a step is one-stage (1) or two-stage (2), got mode {mode}")
        if (horizon == 1 and self.shared_graph_h1) or (horizon != 1 and self.shared_graph_h5):
            kp, sp, kp_moving, sp_moving = self._run_both(horizon, scene, static)
        else:
            kp, sp = self._run_ppm(horizon, scene, static)
            kp_moving, sp_moving = self._run_apm(horizon, scene)
        return self._gate(horizon, scene, kp, sp, kp_moving, sp_moving)

    def _gate(
        self, horizon: int, scene: SceneTensors, kp: Tensor, sp: Tensor, kp_moving: Tensor, sp_moving: Tensor
    ) -> tuple[Tensor, Tensor]:
        """The two-stage step: the PPM's positions where the APM says a node moves, its positions now elsewhere."""
        threshold = self.moving_threshold if horizon == 1 else self.moving_threshold_h5
        kp = torch.where((kp_moving > threshold).unsqueeze(-1), kp, scene.keypoints)
        sp = torch.where((sp_moving > threshold).unsqueeze(-1), sp, scene.spheres)
        return kp, sp

    def _anchor_steps(
        self, scene1: SceneTensors, scene5: SceneTensors, static1: list[StaticGraph]
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The two-stage h=1 step of ``scene1`` and h=5 step of ``scene5``, one state (an anchor) with each
        horizon's action, as stacked passes over their one graph (``anchor_kind`` set; one chunk): (keypoints,
        spheres) after one step, then after five."""
        graph = self.ppm1.graph_with(scene1, static1[0])
        nodes, edges, globals1, mask, receivers, senders = graph
        globals5 = self.ppm5.globals_of(scene5)
        if self.anchor_kind == self.anchor_quad:
            out = self.anchor_a(nodes, edges, torch.stack([globals1, globals1, globals5, globals5]), mask,
                                receivers, senders)  # fmt: skip
            apm1_out, ppm1_out, apm5_out, ppm5_out = out[0, :, :, :2], out[1], out[2, :, :, :2], out[3]
        else:
            both = torch.stack([globals1, globals5])
            apms = self.anchor_a(nodes, edges, both, mask, receivers, senders)
            ppms = self.anchor_b(nodes, edges, both, mask, receivers, senders)
            apm1_out, ppm1_out, apm5_out, ppm5_out = apms[0, :, :, :2], ppms[0], apms[1, :, :, :2], ppms[1]
        kp1, sp1 = self.ppm1.from_output(scene1, ppm1_out)
        kpm1, spm1 = self.apm1.from_output(scene1, apm1_out)
        kp5, sp5 = self.ppm5.from_output(scene5, ppm5_out)
        kpm5, spm5 = self.apm5.from_output(scene5, apm5_out)
        kp1, sp1 = self._gate(1, scene1, kp1, sp1, kpm1, spm1)
        kp5, sp5 = self._gate(self.long_horizon, scene5, kp5, sp5, kpm5, spm5)
        return kp1, sp1, kp5, sp5

    def _run_ppm(self, horizon: int, scene: SceneTensors, static: list[StaticGraph]) -> tuple[Tensor, Tensor]:
        """The PPM at ``horizon`` over the scene, chunk by chunk."""
        kps: list[Tensor] = []
        sps: list[Tensor] = []
        for i, part in enumerate(self._chunks(scene)):
            # TorchScript calls submodules by attribute only, hence one branch per module.
            if horizon == 1:
                kp, sp = self.ppm1(part, self.ppm1.graph_with(part, static[i]))
            else:
                kp, sp = self.ppm5(part, self.ppm5.graph_with(part, static[i]))
            kps.append(kp)
            sps.append(sp)
        if len(kps) == 1:  # one chunk: its tensors, not copies (a step's four copies were 2% of one scene's)
            return kps[0], sps[0]
        return torch.cat(kps), torch.cat(sps)

    def _run_apm(self, horizon: int, scene: SceneTensors) -> tuple[Tensor, Tensor]:
        """The APM at ``horizon`` over the scene, chunk by chunk, on the graph it builds itself."""
        kps: list[Tensor] = []
        sps: list[Tensor] = []
        for part in self._chunks(scene):
            if horizon == 1:
                kp, sp = self.apm1(part)
            else:
                kp, sp = self.apm5(part)
            kps.append(kp)
            sps.append(sp)
        if len(kps) == 1:  # one chunk: its tensors, not copies (a step's four copies were 2% of one scene's)
            return kps[0], sps[0]
        return torch.cat(kps), torch.cat(sps)

    def _run_both(
        self, horizon: int, scene: SceneTensors, static: list[StaticGraph]
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """PPM positions and APM probabilities at ``horizon`` from one graph per chunk."""
        kps: list[Tensor] = []
        sps: list[Tensor] = []
        kp_moving: list[Tensor] = []
        sp_moving: list[Tensor] = []
        for i, part in enumerate(self._chunks(scene)):
            if horizon == 1:
                graph = self.ppm1.graph_with(part, static[i])
                if self.pair1.paired and part.keypoints.shape[0] <= self.paired_scenes:
                    nodes, edges, globals_, mask, receivers, senders = graph
                    out = self.pair1(nodes, edges, globals_, mask, receivers, senders)
                    kpm, spm = self.apm1.from_output(part, out[0, :, :, :2])
                    kp, sp = self.ppm1.from_output(part, out[1])
                else:
                    kp, sp = self.ppm1(part, graph)
                    kpm, spm = self.apm1(part, graph)
            else:
                graph = self.ppm5.graph_with(part, static[i])
                if self.pair5.paired and part.keypoints.shape[0] <= self.paired_scenes:
                    nodes, edges, globals_, mask, receivers, senders = graph
                    out = self.pair5(nodes, edges, globals_, mask, receivers, senders)
                    kpm, spm = self.apm5.from_output(part, out[0, :, :, :2])
                    kp, sp = self.ppm5.from_output(part, out[1])
                else:
                    kp, sp = self.ppm5(part, graph)
                    kpm, spm = self.apm5(part, graph)
            kps.append(kp)
            sps.append(sp)
            kp_moving.append(kpm)
            sp_moving.append(spm)
        if len(kps) == 1:
            return kps[0], sps[0], kp_moving[0], sp_moving[0]
        return torch.cat(kps), torch.cat(sps), torch.cat(kp_moving), torch.cat(sp_moving)

    def _chunks(self, s: SceneTensors) -> list[SceneTensors]:
        if s.keypoints.shape[0] <= self.chunk:  # one chunk: the scene itself, not eleven slices of it
            return [s]
        parts: list[SceneTensors] = []
        for i in range(0, s.keypoints.shape[0], self.chunk):
            j = min(i + self.chunk, s.keypoints.shape[0])
            parts.append(SceneTensors(
                s.keypoints[i:j], s.grasped[i:j], s.connectivity, s.spheres[i:j], s.sphere_radii[i:j],
                s.sphere_mask[i:j], s.action_start[i:j], s.action_end[i:j], s.action_radius[i:j],
                s.previous_keypoints[i:j], s.previous_spheres[i:j],
            ))  # fmt: skip
        return parts

    @torch.jit.export
    def rollout(
        self,
        mode: int,
        steps: int,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        trajectory: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """(keypoints (B, T, K, 3), spheres (B, T, M, 3)) after steps 1..T."""
        if previous_keypoints.shape != keypoints.shape or previous_spheres.shape != spheres.shape:
            raise ValueError("the previous state must have the shapes of the current one")
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        if trajectory.dim() != 3 or trajectory.shape[0] != keypoints.shape[0] or trajectory.shape[2] != 3:
            raise ValueError("trajectory must have shape (B, T + 1, 3)")
        if trajectory.shape[1] < steps + 1:
            raise ValueError(f"a {steps}-step rollout needs {steps + 1} trajectory points, got {trajectory.shape[1]}")
        # Grasp flags, radii and masks stay as given: the static graphs hold for every step.
        start = SceneTensors(
            keypoints, grasped, connectivity, spheres, sphere_radii, sphere_mask, trajectory[:, 0],
            trajectory[:, 1], action_radius, previous_keypoints, previous_spheres,
        )  # fmt: skip
        static1 = self._static(1, start)
        kp_out: list[Tensor] = []
        sp_out: list[Tensor] = []
        if mode == self.one_stage or mode == self.two_stage:
            kp, sp, prev_kp, prev_sp = keypoints, spheres, previous_keypoints, previous_spheres
            for t in range(steps):
                next_kp, next_sp = self._step(mode, 1, SceneTensors(
                    kp, grasped, connectivity, sp, sphere_radii, sphere_mask,
                    trajectory[:, t], trajectory[:, t + 1], action_radius, prev_kp, prev_sp,
                ), static1)  # fmt: skip
                prev_kp, prev_sp, kp, sp = kp, sp, next_kp, next_sp
                kp_out.append(kp)
                sp_out.append(sp)
        elif mode == self.mixed_horizon:
            # An anchor's two steps as stacked passes, on the scenes of one chunk that pairs.
            stacked = self.anchor_kind != 0 and keypoints.shape[0] <= min(self.paired_scenes, self.chunk)
            static5 = static1 if stacked else self._static(self.long_horizon, start)
            anchor_kp, anchor_sp = keypoints, spheres
            anchor_prev_kp, anchor_prev_sp = previous_keypoints, previous_spheres
            for a in range(0, steps, self.long_horizon):
                kp, sp, prev_kp, prev_sp = anchor_kp, anchor_sp, anchor_prev_kp, anchor_prev_sp
                has_anchor = a + self.long_horizon <= steps
                # The h=5 step from the anchor (a last, shorter segment has none: its scene goes unused).
                scene5 = SceneTensors(
                    anchor_kp, grasped, connectivity, anchor_sp, sphere_radii, sphere_mask, trajectory[:, a],
                    trajectory[:, min(a + self.long_horizon, steps)], action_radius, anchor_prev_kp, anchor_prev_sp,
                )  # fmt: skip
                next5_kp, next5_sp = anchor_kp, anchor_sp
                for t in range(a, min(a + self.long_horizon - 1, steps)):
                    scene1 = SceneTensors(
                        kp, grasped, connectivity, sp, sphere_radii, sphere_mask,
                        trajectory[:, t], trajectory[:, t + 1], action_radius, prev_kp, prev_sp,
                    )  # fmt: skip
                    if stacked and has_anchor and t == a:
                        next_kp, next_sp, next5_kp, next5_sp = self._anchor_steps(scene1, scene5, static1)
                    else:
                        next_kp, next_sp = self._step(self.two_stage, 1, scene1, static1)
                    prev_kp, prev_sp, kp, sp = kp, sp, next_kp, next_sp
                    kp_out.append(kp)
                    sp_out.append(sp)
                if has_anchor:
                    if not stacked:
                        next5_kp, next5_sp = self._step(self.two_stage, self.long_horizon, scene5, static5)
                    # The anchor's history: the h=1 chain's last step, moved to the anchor. The chain's last
                    # frame itself would mix two predictions: where they disagree, the anchor's velocity input
                    # is their gap, and the next h=5 step extrapolates it (task 9: 123 mm at 60 steps, 27 so).
                    anchor_prev_kp, anchor_prev_sp = next5_kp - (kp - prev_kp), next5_sp - (sp - prev_sp)
                    anchor_kp, anchor_sp = next5_kp, next5_sp
                    kp_out.append(anchor_kp)
                    sp_out.append(anchor_sp)
        else:
            raise ValueError(f"mode must be 1 (one-stage), 2 (two-stage) or 3 (mixed-horizon), got {mode}")
        return torch.stack(kp_out, dim=1), torch.stack(sp_out, dim=1)

    def forward(
        self,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        trajectory: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
        steps: int,
        mode: int = 3,
    ) -> tuple[Tensor, Tensor]:
        """A rollout (see :meth:`rollout`); mixed-horizon unless told."""
        return self.rollout(
            mode, steps, keypoints, grasped, connectivity, spheres, sphere_radii, sphere_mask, trajectory,
            action_radius, previous_keypoints, previous_spheres,
        )  # fmt: skip

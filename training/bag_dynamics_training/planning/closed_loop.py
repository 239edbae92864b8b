# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The planning example in a closed loop: replan every ``replan_every`` frames from what the
simulator shows (receding horizon), the open loop's first choice as the first decision.

The world is :class:`~bag_dynamics_training.sim.live.LiveWorld`, the physics behind the
``bag_world`` node, stepped frame by frame; it starts from the open loop's start scene and
chases the same goal, so the open and the closed loop of a start differ only by the replans.
A replan predicts the family's continuations of the current action (the action itself
continued first, so replanning never predicts worse than going on) to the episode's end (the
goal is a final shape: the horizon shrinks as the episode runs out), from the current and the
previous frame, and keeps the cheapest. Deterministic per seed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bag_dynamics_training.planning.actions import ActionFamily, StartScene
from bag_dynamics_training.planning.planner import Planner, shape_cost
from bag_dynamics_training.scene import SceneState
from bag_dynamics_training.sim.live import LiveFrame, LiveWorld
from bag_dynamics_training.tasks import TIME_STEP


def state_of(current: LiveFrame, previous: LiveFrame) -> SceneState:
    """The model's state from two consecutive frames (the same frame twice at rest)."""
    return SceneState(current.keypoints, current.grasped, current.spheres, current.sphere_radii,
                      previous.keypoints, previous.spheres)  # fmt: skip


def run_closed_loop(
    world: LiveWorld,
    family: ActionFamily,
    planner: Planner,
    scene: StartScene,
    first: Any,
    goal: np.ndarray,
    steps: int,
    replan_every: int,
    candidates: int,
    rng: np.random.Generator,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Execute ``first`` in ``world`` (reset to the start's seed by the caller), replanning every
    ``replan_every`` frames; return the row, the keypoints of every frame (steps + 1, K, 3) and the
    controlled object's path (steps + 1, 3)."""
    path = first.positions(steps)
    if world.pushing:
        world.place(path[0])
    frames = [world.frame]
    action, since, decisions = first, 0, []
    for t in range(steps):
        if t and t % replan_every == 0:
            remaining = steps - t
            here = frames[-1].controlled
            options = family.continuations(action, since * TIME_STEP, here, rng, candidates, remaining)
            trajectories = np.stack([o.positions(remaining) for o in options])
            plan = planner.plan(state_of(frames[-1], frames[-2]), trajectories, scene.radius, remaining, goal)
            decisions.append({"frame": t, "kept": plan.best == 0, "predicted_cost_m": float(plan.costs[plan.best]),
                              "candidates": len(options), "planning_s": plan.seconds})  # fmt: skip
            action, since, path = options[plan.best], 0, trajectories[plan.best]
        frames.append(world.step(path[since + 1]))
        since += 1
    keypoints = np.stack([f.keypoints for f in frames])
    row = {
        "replan_every": replan_every,
        "simulated_cost_m": float(shape_cost(keypoints[-1][None], goal)[0]),
        "decisions": decisions,
        "replans_kept": sum(d["kept"] for d in decisions),
        "median_planning_s": float(np.median([d["planning_s"] for d in decisions])) if decisions else 0.0,
        "model_calls": candidates * len(decisions),
        "final_action": family.record(action),
    }
    return row, keypoints, np.stack([f.controlled for f in frames])


def summarize_closed(rows: list[dict[str, Any]], success_m: float) -> dict[str, Any] | None:
    """The closed loop against the open loop's chosen action, the random one and the oracle, per start."""
    judged = [r for r in rows if "closed_loop" in r and "failed" not in r["closed_loop"]]
    if not judged:
        return None
    closed = np.array([r["closed_loop"]["simulated_cost_m"] for r in judged])
    opened = np.array([r["simulated_cost_m"]["chosen"] for r in judged])
    random = np.array([r["simulated_cost_m"]["random"] for r in judged])
    per_decision = [d["planning_s"] for r in judged for d in r["closed_loop"]["decisions"]]
    summary: dict[str, Any] = {
        "starts": len(judged),
        "failed": sum("failed" in r.get("closed_loop", {}) for r in rows),
        "replan_every": judged[0]["closed_loop"]["replan_every"],
        "mean_simulated_cost_m": {
            "closed loop": float(closed.mean()),
            "open loop": float(opened.mean()),
            "random": float(random.mean()),
        },
        "closed_beats_open": int((closed < opened).sum()),
        "closed_beats_random": int((closed < random).sum()),
        "success": {"closed loop": int((closed <= success_m).sum()), "open loop": int((opened <= success_m).sum())},
        "median_planning_s_per_decision": float(np.median(per_decision)) if per_decision else 0.0,
    }
    if all("oracle_cost_m" in r for r in judged):
        oracle = np.array([r["oracle_cost_m"] for r in judged])
        summary["mean_regret_m"] = {"closed loop": float((closed - oracle).mean()),
                                    "open loop": float((opened - oracle).mean()),
                                    "random": float((random - oracle).mean())}  # fmt: skip
        summary["closed_beats_oracle"] = int((closed < oracle).sum())
    return summary


def closed_lines(summary: dict[str, Any] | None, noun: str, success_m: float) -> list[str]:
    """The report's closed-loop paragraph."""
    if not summary:
        return []
    n, m = summary["starts"], summary["mean_simulated_cost_m"]
    text = (
        f"Closed loop (replanning every {summary['replan_every']} frames from the simulated state, the open loop's "
        f"choice first; {n} starts): mean simulated cost {m['closed loop'] * 1000:.1f} mm against the open loop's "
        f"{m['open loop'] * 1000:.1f} mm and the random {noun}'s {m['random'] * 1000:.1f} mm; better than the open "
        f"loop on {summary['closed_beats_open']}/{n} starts, than the random {noun} on "
        f"{summary['closed_beats_random']}/{n}; within {success_m * 1000:g} mm of the goal on "
        f"{summary['success']['closed loop']}/{n} (open loop {summary['success']['open loop']}/{n}); median "
        f"planning time per decision {summary['median_planning_s_per_decision']:.2f} s."
    )
    if "mean_regret_m" in summary:
        r = summary["mean_regret_m"]
        text += (f" Regret against the best open-loop candidate: closed loop {r['closed loop'] * 1000:.1f} mm, "
                 f"open loop {r['open loop'] * 1000:.1f} mm, random {r['random'] * 1000:.1f} mm (the closed loop "
                 f"beats the best open-loop candidate on {summary['closed_beats_oracle']}/{n}).")  # fmt: skip
    if summary["failed"]:
        text += f" {summary['failed']} closed loop(s) failed in the simulator."
    return [text, ""]

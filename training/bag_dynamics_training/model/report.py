# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Evaluate a bundle on dataset bags and write a report a person reads."""

from __future__ import annotations

import json
from pathlib import Path

from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.evaluate import evaluate


def evaluate_bundle_on_bags(bundle_path: Path | str, splits: dict[str, list[Path]], out: Path | str,
                            *, steps: int = 60, progress: bool = True) -> Path:  # fmt: skip
    bundle = load_bundle(bundle_path)
    episodes = {}
    for split, bags in splits.items():
        episodes[split] = []
        for bag in bags:
            contents = load_episodes(bag)
            if contents.spec != bundle.spec:
                raise DatasetError(f"{bag}: its keypoint spec is not the bundle's ({bundle.path}): "
                                   f"{contents.spec.difference(bundle.spec)}")  # fmt: skip
            episodes[split] += contents.episodes
    out = Path(out)
    results = evaluate(bundle.predictor, bundle.spec, episodes, out, steps=steps, title=f"task {bundle.task_index}",
                       damping=bundle.damping, linear=bundle.linear, served_mode=bundle.serving_mode,
                       progress=progress)  # fmt: skip
    (out / "report.md").write_text(markdown(results, bundle.manifest))
    return out


MODELS = ("zero-motion", "constant-velocity", "damped-velocity", "linear-dynamics", "one-stage", "two-stage")
LONG = ("zero-motion", "damped-velocity", "linear-dynamics", "linear-follow", "one-stage", "two-stage",
        "mixed-horizon")  # fmt: skip
SINGLE_BASELINES = ("zero-motion", "constant-velocity", "damped-velocity", "linear-dynamics")
# The bar of issue 21: over 60 steps the served mode at most this times the linear dynamics rollout.
LINEAR_BAR = 0.8


def _mm(value: float) -> str:
    return f"{value * 1000:.2f}"


def _wins(paired: dict, model: str, other: str) -> str:
    w = paired[model][other]
    return f"{w['wins']}/{w['episodes']}"


def linear_bars(results: dict, served: str) -> list[str]:
    """The bar of issue 21 in words: the best single-step mode below the linear
    dynamics step; over the long horizon the served mode at most 0.8 x the
    linear dynamics rollout, below linear follow, and better than the linear
    rollout on most episodes."""
    test = "test" if "test" in results["single_step"] else next(iter(results["single_step"]))
    single = results["single_step"][test]
    if "linear-dynamics" not in single:
        return []
    best = min(("one-stage", "two-stage"), key=lambda m: single[m]["keypoints"]["mean"])
    b, lin = single[best]["keypoints"]["mean"], single["linear-dynamics"]["keypoints"]["mean"]
    paired = results["single_step_paired"][test]
    lines = [f"Bar of issue 21, single step: best mode {best} {_mm(b)} mm, linear dynamics {_mm(lin)} mm "
             f"({b / lin:.2f} x): {'met' if b < lin else 'not met'}; episodes where it beats linear dynamics "
             f"{_wins(paired, best, 'linear-dynamics')}."]  # fmt: skip
    for action, models in results["long_horizon"].items():
        mine = models[served]["mean_over_steps"]
        lin, follow = models["linear-dynamics"]["mean_over_steps"], models["linear-follow"]["mean_over_steps"]
        w = results["long_horizon_paired"][action][served]["linear-dynamics"]
        ok = mine <= LINEAR_BAR * lin and mine < follow and 2 * w["wins"] > w["episodes"]
        lines.append(f"Bar of issue 21, long horizon ({action}): served mode {served} {_mm(mine)} mm = "
                     f"{mine / lin:.2f} x linear dynamics {_mm(lin)} mm (needs <= {LINEAR_BAR:.2f}), linear follow "
                     f"{_mm(follow)} mm: {'met' if ok else 'not met'}; episodes where it beats linear dynamics "
                     f"{w['wins']}/{w['episodes']}.")  # fmt: skip
    return lines


def claims(results: dict, served: str = "mixed-horizon") -> list[str]:
    """The paper's three claims and this project's bars, in words, from the numbers."""
    lines = []
    test = "test" if "test" in results["single_step"] else next(iter(results["single_step"]))
    single = results["single_step"][test]
    one, two = single["one-stage"]["keypoints"]["mean"], single["two-stage"]["keypoints"]["mean"]
    zero, damped = single["zero-motion"]["keypoints"]["mean"], single["damped-velocity"]["keypoints"]["mean"]
    paired = results["single_step_paired"][test]
    verdict = "holds" if two < one else "does not hold"
    lines.append(f"1. Two-stage beats one-stage single-step: {verdict} on {test} ({_mm(two)} vs {_mm(one)} mm; "
                 f"better on {_wins(paired, 'two-stage', 'one-stage')} episodes).")  # fmt: skip
    stiffness = results.get("single_step_by_stiffness", {})
    if len(stiffness) > 1:
        parts = ", ".join(f"{k}: two-stage {_mm(v['two-stage']['mean'])} vs one-stage {_mm(v['one-stage']['mean'])}"
                          for k, v in stiffness.items())  # fmt: skip
        lines.append(f"2. Two-stage vs one-stage per stiffness: {parts} mm.")
    else:
        only = next(iter(stiffness), "one stiffness")
        lines.append(f"2. Per stiffness: this evaluation holds only the {only} bag; the soft-vs-stiff comparison "
                     "needs the other task of the pair.")  # fmt: skip
    for action, models in results["long_horizon"].items():
        mixed, twol = models["mixed-horizon"]["mean_over_steps"], models["two-stage"]["mean_over_steps"]
        lp = results["long_horizon_paired"][action]
        verdict = "holds" if mixed < twol else "does not hold"
        lines.append(f"3. Mixed-horizon beats two-stage over 60 steps ({action}): {verdict} (mean over steps "
                     f"{_mm(mixed)} vs {_mm(twol)} mm; better on {_wins(lp, 'mixed-horizon', 'two-stage')} "
                     "episodes).")  # fmt: skip
    best = min(("one-stage", "two-stage"), key=lambda m: single[m]["keypoints"]["mean"])
    b = single[best]["keypoints"]["mean"]
    ok = b <= 0.7 * zero and b < damped
    lines.append(f"\nBar of issue 9, single step: best mode {best} {_mm(b)} mm = {b / zero:.2f} x zero-motion "
                 f"(needs <= 0.70) and {'below' if b < damped else 'not below'} damped-velocity {_mm(damped)} mm: "
                 f"{'met' if ok else 'not met'}; episodes where it beats zero-motion "
                 f"{_wins(paired, best, 'zero-motion')}, damped-velocity "
                 f"{_wins(paired, best, 'damped-velocity')}.")  # fmt: skip
    for action, models in results["long_horizon"].items():
        mixed, zl = models["mixed-horizon"]["mean_over_steps"], models["zero-motion"]["mean_over_steps"]
        twol = models["two-stage"]["mean_over_steps"]
        lp = results["long_horizon_paired"][action]
        ok = mixed <= 0.8 * zl and mixed < twol
        lines.append(f"Bar of issue 9, long horizon ({action}): mixed-horizon {_mm(mixed)} mm = {mixed / zl:.2f} x "
                     f"zero-motion (needs <= 0.80), two-stage {_mm(twol)} mm: {'met' if ok else 'not met'}; "
                     f"episodes where mixed-horizon beats zero-motion {_wins(lp, 'mixed-horizon', 'zero-motion')}, "
                     f"two-stage {_wins(lp, 'mixed-horizon', 'two-stage')}.")  # fmt: skip
    return lines + linear_bars(results, served)


def served_mode(manifest: dict) -> str:
    """The mode a node serves by default (``mode: auto``): the bundle's choice on validation."""
    return str(manifest.get("serving", {}).get("mode", "mixed-horizon"))


def _names(paths: object) -> str:
    """Bag folders by name (manifests record the exporting machine's paths)."""
    items = paths if isinstance(paths, list) else [paths]
    return ", ".join(f"`{Path(str(p)).name}`" for p in items)


def model_inputs(manifest: dict) -> str:
    """The models' inputs in words, from their configs (one frame, motion history, mesh space, priors)."""
    parts = []
    configs = [m.get("config", {}).get("model", {}) for m in manifest.get("modules", {}).values()]
    if any(c.get("motion_history") for c in configs):
        parts.append("motion history (the previous frame)")
    else:
        parts.append("single frame")
    if any(c.get("mesh_space") for c in configs):
        parts.append("mesh space (rest template)")
    priors = sorted({"linear prior" if c.get("linear_prior") else "damped-velocity prior"
                     for c in configs if c.get("linear_prior") or c.get("velocity_residual")})  # fmt: skip
    parts += priors
    runs = [m.get("config", {}) for m in manifest.get("modules", {}).values()]
    steps = max((int(r.get("rollout_steps", 1)) for r in runs), default=1)
    if steps > 1:
        weights = sorted({float(r.get("first_step_weight", 1.0)) for r in runs if r.get("rollout_steps", 1) > 1})
        weighed = f" (the first step weighing {'/'.join(f'{w:g}' for w in weights)})" if weights != [1.0] else ""
        parts.append(f"PPM trained on {steps}-step rollouts{weighed}")
    return ", ".join(parts)


def markdown(results: dict, manifest: dict) -> str:
    task = manifest["task"]
    damping = results.get("damping", {})
    lines = [
        f"# Evaluation: task {task['index']} ({task['stem']})",
        "",
        "Mean keypoint error per frame in millimetres (mean ± std over frames). Baselines: zero-motion predicts "
        "no change; constant-velocity repeats each point's last one-step displacement; damped-velocity scales it "
        f"by a factor per horizon fitted by least squares on {', '.join(map(str, damping.get('fitted_on', ['?'])))} "
        f"(h=1: {damping.get('factors', [0, float('nan')])[1]:.3f}). Action-aware baselines of the models' own "
        "inputs, fitted on the same training data: linear-dynamics is one least-squares map per keypoint of its "
        "last displacement, the controlled object's step and its offset from it (spheres share one map), fed "
        "back over the long horizon; linear-follow moves each keypoint by a fitted 3x3 map of the controlled "
        "object's displacement since frame 0 (open loop). Single step: every frame t >= 1 (frame t-1 is "
        "the motion history). Long horizon: from frame 0 (at rest, so the velocity baselines equal zero-motion), "
        "predictions fed back.",
        "",
        f"Model inputs: {model_inputs(manifest)}. Served by default (`mode: auto`): {served_mode(manifest)}"
        + (
            f", chosen on {_names(manifest['serving'].get('chosen_on', ['validation']))}"
            if "serving" in manifest
            else ""
        )
        + ".",
        "",
        "## What the numbers say",
        "",
        *claims(results, served_mode(manifest)),
        "",
        "## Single step",
        "",
        "| split | frames | " + " | ".join(MODELS) + " |",
        "|---|---|" + "---|" * len(MODELS),
    ]
    for split, models in results["single_step"].items():
        cells = [f"{_mm(models[m]['keypoints']['mean'])} ± {_mm(models[m]['keypoints']['std'])}" for m in MODELS]
        lines.append(f"| {split} | {models['zero-motion']['keypoints']['count']} | " + " | ".join(cells) + " |")
    lines += ["", "Paired per episode (episodes where the model's mean single-step error is lower):", "",
              "| split | model | " + " | ".join(f"vs {b}" for b in SINGLE_BASELINES) + " |",
              "|---|---|" + "---|" * len(SINGLE_BASELINES)]  # fmt: skip
    for split, paired in results["single_step_paired"].items():
        for model in ("one-stage", "two-stage"):
            cells = [_wins(paired, model, b) if b in paired[model] else "-" for b in SINGLE_BASELINES]
            lines.append(f"| {split} | {model} | " + " | ".join(cells) + " |")
    stiffness = results.get("single_step_by_stiffness", {})
    if stiffness:
        lines += ["", "Per stiffness (all splits):", "", "| stiffness | " + " | ".join(MODELS) + " |",
                  "|---|" + "---|" * len(MODELS)]  # fmt: skip
        for stiff, models in stiffness.items():
            lines.append(f"| {stiff} | " + " | ".join(_mm(models[m]["mean"]) if m in models else "-" for m in MODELS)
                         + " |")  # fmt: skip
    lines += ["", "## Long horizon (keypoints, mm; steps 1 / 5 / 20 / 60 and the mean over all steps)", "",
              "| action | episodes | model | 1 | 5 | 20 | last | mean 1..T | beats zero-motion | beats two-stage "
              "| beats linear-dynamics |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for action, models in results["long_horizon"].items():
        paired = results["long_horizon_paired"][action]
        for model in LONG:
            if model not in models:
                continue
            r = models[model]
            mean = r["keypoints_mean"]
            picks = [_mm(mean[i]) if i < len(mean) else "-" for i in (0, 4, 19)] + [_mm(mean[-1])]
            beats = _wins(paired, model, "zero-motion") if model in paired else "-"
            beats_two = _wins(paired, model, "two-stage") if model in paired and "two-stage" in paired[model] else "-"
            beats_lin = (_wins(paired, model, "linear-dynamics")
                         if model in paired and "linear-dynamics" in paired[model] else "-")  # fmt: skip
            lines.append(f"| {action} | {r['episodes']} | {model} | " + " | ".join(picks)
                         + f" | {_mm(r['mean_over_steps'])} | {beats} | {beats_two} | {beats_lin} |")  # fmt: skip
    gates = manifest.get("apm_gates", {})
    if gates:
        lines += ["", "## The two-stage gate (validation split)", "",
                  "A node takes the PPM's position where the APM's probability of moving exceeds the gate, else "
                  "it stays. The gate is chosen per horizon on the validation split for the smallest two-stage "
                  "keypoint error (grid 0.05-0.95); below, the APM's classes at the gate.", "",
                  "| horizon | gate | two-stage error | one-stage error | moved precision | moved recall | "
                  "still precision | still recall |",
                  "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for name, g in sorted(gates.items()):
            lines.append(f"| {name} | {g['threshold']:.2f} | {_mm(g['keypoint_error_m'])} | "
                         f"{_mm(g['one_stage_error_m'])} | {g['moved_precision']:.2f} | {g['moved_recall']:.2f} | "
                         f"{g['still_precision']:.2f} | {g['still_recall']:.2f} |")  # fmt: skip
    apm = {name: s["classification"] for name, s in manifest.get("training", {}).items() if "classification" in s}
    if apm:
        lines += ["", "## APM on balanced terms (validation split)", "",
                  "The APM as a classifier: its threshold for the best balanced accuracy (mean of the two "
                  "classes' recalls) on validation; the classes are not weighted in the loss. "
                  + ("The two-stage model gates with the threshold of the section above." if gates else
                     "The two-stage model gates with this threshold."), "",
                  "| module | moved share | threshold | moved precision | moved recall | still precision | "
                  "still recall | balanced accuracy | at 0.5: moved recall / still recall |",
                  "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for name, c in sorted(apm.items()):
            t, half = c["tuned"], c["at_0.5"]
            lines.append(f"| {name} | {c['moved_share']:.2f} | {t['threshold']:.2f} | {t['moved_precision']:.2f} | "
                         f"{t['moved_recall']:.2f} | {t['still_precision']:.2f} | {t['still_recall']:.2f} | "
                         f"{t['balanced_accuracy']:.2f} | {half['moved_recall']:.2f} / "
                         f"{half['still_recall']:.2f} |")  # fmt: skip
    training = {name: {k: v for k, v in s.items() if k not in ("bags", "content_keys", "normalization")}
                for name, s in manifest.get("training", {}).items()}  # fmt: skip
    if training:
        lines += ["", "## Training", "", "```json", json.dumps(training, indent=1), "```", ""]
    return "\n".join(lines)

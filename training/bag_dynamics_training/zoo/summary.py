# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The summary of every published task (``models/task<N>/report/results.json``):
``models/README.md`` with a table of each task's single-step and 60-step
errors per mode beside the baselines, the paper's three questions answered
across tasks, and the paper's three figures with the baselines:
single-step error per split with the spread over tasks, per stiffness, and
the long-horizon error per action with bands over tasks."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bag_dynamics_training.atomic import write_text
from bag_dynamics_training.model.ablation import CHOSEN_FILE
from bag_dynamics_training.model.bundle import read_manifest
from bag_dynamics_training.tasks import task
from bag_dynamics_training.zoo.config import ZooConfig, recipe_difference, settings_text
from bag_dynamics_training.zoo.publish import (
    ABLATION_DIR,
    BUDGET_FILE,
    MODELS,
    bundle_dir,
    models_dir,
    published_with,
)

SUMMARY = "README.md"
DEFAULT = ZooConfig()  # bagdyn zoo's default models, budget and counts
SINGLE = ("zero-motion", "damped-velocity", "one-stage", "two-stage")
LONG = ("zero-motion", "damped-velocity", "one-stage", "two-stage", "mixed-horizon")
LINEAR = ("linear-dynamics", "linear-follow")  # in reports evaluated since the action-aware baselines exist
LINEAR_BAR = 0.8  # issue 21: over 60 steps the served mode at most this times the linear dynamics rollout
COLOURS = {
    "zero-motion": "0.6",
    "constant-velocity": "0.4",
    "damped-velocity": "0.25",
    "linear-dynamics": "tab:red",
    "linear-follow": "tab:brown",
    "one-stage": "tab:blue",
    "two-stage": "tab:orange",
    "mixed-horizon": "tab:green",
}


def load_results(root: Path) -> dict[int, dict[str, Any]]:
    """Task index -> results.json of every published task, in task order."""
    found = {}
    for report in (root / MODELS).glob("task*/report/results.json"):
        index = int(report.parents[1].name.removeprefix("task"))
        found[index] = json.loads(report.read_text())
    return dict(sorted(found.items()))


def _test(results: dict) -> dict:
    return results["single_step"]["test"]


def _long(results: dict) -> dict:
    return next(iter(results["long_horizon"].values()))


def _mm(value: float) -> str:
    return f"{value * 1000:.2f}"


def _mean_std(values: np.ndarray) -> str:
    return f"{_mm(values.mean())} ± {_mm(values.std())}"


def _questions(all_results: dict[int, dict]) -> list[str]:
    """The paper's three questions (its Sec. V), answered from every published task's test split."""
    if not all_results:
        return ["No task is published yet."]

    def single(model: str, indices: list[int] | None = None) -> np.ndarray:
        chosen = indices if indices is not None else list(all_results)
        return np.array([_test(all_results[i])[model]["keypoints"]["mean"] for i in chosen])

    one, two, zero = single("one-stage"), single("two-stage"), single("zero-motion")
    wins = int((two < one).sum())
    lower_mean, lower_spread = two.mean() < one.mean(), two.std() < one.std()
    verdict = ("we agree" if lower_mean and lower_spread and wins == len(one) else
               "we agree on the mean" if lower_mean else "we disagree")  # fmt: skip
    lines = [
        f"1. **Does the APM help (two-stage vs one-stage, single step)?** Over {len(one)} tasks (mean ± std over "
        f"tasks): two-stage {_mean_std(two)} mm, one-stage {_mean_std(one)} mm, zero-motion {_mean_std(zero)} mm; "
        f"two-stage is better on {wins} of {len(one)} tasks. The paper: two-stage lowers the mean error and the "
        f"inter-task variance. Here: {verdict}."
    ]
    by_stiffness: dict[str, list[int]] = {}
    for index in all_results:
        by_stiffness.setdefault(task(index).stiffness, []).append(index)
    parts = []
    for stiffness, indices in sorted(by_stiffness.items()):
        best = np.minimum(single("one-stage", indices), single("two-stage", indices))
        two_s, zero_s = single("two-stage", indices), single("zero-motion", indices)
        parts.append(f"{stiffness} ({len(indices)} tasks): best mode {_mean_std(best)} mm, two-stage "
                     f"{_mean_std(two_s)}, zero-motion {_mean_std(zero_s)}")  # fmt: skip
    if len(by_stiffness) > 1:
        soft = np.minimum(single("one-stage", by_stiffness["soft"]), single("two-stage", by_stiffness["soft"]))
        stiff = np.minimum(single("one-stage", by_stiffness["stiff"]), single("two-stage", by_stiffness["stiff"]))
        gap, spread = stiff.mean() - soft.mean(), max(soft.std(), stiff.std())
        note = (f" The paper: soft tasks have the smaller error, by less than the inter-task spread. Here the soft "
                f"ones are {'smaller' if gap > 0 else 'larger'} by {_mm(abs(gap))} mm, "
                f"{'less' if abs(gap) < spread else 'more'} than the spread ({_mm(spread)} mm): "
                f"{'we agree' if gap > 0 and abs(gap) < spread else 'we disagree'}.")  # fmt: skip
        pairs = [i for i in by_stiffness["soft"] if i + 10 in all_results]
        if pairs:
            soft_p = np.minimum(single("one-stage", pairs), single("two-stage", pairs))
            stiff_p = np.minimum(
                single("one-stage", [i + 10 for i in pairs]), single("two-stage", [i + 10 for i in pairs])
            )
            note += (f" On the {len(pairs)} pairs of the same row with both stiffnesses (tasks "
                     f"{', '.join(f'{i}/{i + 10}' for i in pairs)}): soft {_mm(soft_p.mean())} vs stiff "
                     f"{_mm(stiff_p.mean())} mm, the soft one smaller on {int((soft_p < stiff_p).sum())}.")  # fmt: skip
    else:
        note = " Only one stiffness is published so far: no comparison yet."
    lines.append("2. **Soft vs stiff bag (single step)?** " + "; ".join(parts) + "." + note)
    per_action: dict[str, list[dict]] = {}
    for r in all_results.values():
        for action, models in r["long_horizon"].items():
            per_action.setdefault(action, []).append({m: models[m]["mean_over_steps"] for m in LONG})
    parts = []
    for action, rows in sorted(per_action.items()):
        mixed, twol, onel, zl = (np.array([row[m] for row in rows]) for m in
                                 ("mixed-horizon", "two-stage", "one-stage", "zero-motion"))  # fmt: skip
        parts.append(f"{action} ({len(rows)} tasks): mixed-horizon {_mm(mixed.mean())}, two-stage {_mm(twol.mean())}, "
                     f"one-stage {_mm(onel.mean())}, zero-motion {_mm(zl.mean())} mm; mixed-horizon better than "
                     f"two-stage on {int((mixed < twol).sum())}, two-stage better than one-stage on "
                     f"{int((twol < onel).sum())}")  # fmt: skip
    lines.append(
        "3. **Does mixed-horizon help over 60 steps (mean over steps 1-60)?** " + "; ".join(parts) + ". The paper: "
        "two-stage beats one-stage for every action, and mixed-horizon beats two-stage over the longer term (by "
        "much when opening, marginally when pushing). Where a count above is below its task count, we disagree "
        "for those tasks."
    )
    return lines


def _served(results: dict) -> str:
    return str(results.get("served_mode", "mixed-horizon"))


def _ratio(value: float) -> str:
    """A ratio to a bar of 1 to two decimals, or three where two would round it onto the bar."""
    return f"{value:.3f}" if abs(value - 1) < 0.005 else f"{value:.2f}"


def _linear_section(all_results: dict[int, dict]) -> list[str]:
    """Every task against the action-aware baselines, where its report has them: the bar of issue 21."""
    have = {i: r for i, r in all_results.items() if "linear-dynamics" in _test(r)}
    missing = [i for i in all_results if i not in have]
    lines = [
        "## Against the linear baselines of the same inputs",
        "",
        "Linear dynamics: one least-squares map per keypoint of its last displacement, the controlled object's "
        "step and its offset from it (single step, and fed back over 60 steps); linear follow: each keypoint "
        "moved by a fitted 3x3 map of the controlled object's displacement since frame 0. Both fitted on the "
        "task's training split. The bar (issue 21): single step, the best mode below linear dynamics; over 60 "
        f"steps the served mode (`mode: auto`) at most {LINEAR_BAR} x linear dynamics, below linear follow, and "
        "better than the linear rollout on most test episodes.",
        "",
    ]
    if have:
        lines += ["| task | action | single: best mode | linear dynamics | best / linear | 60 steps: served mode "
                  "| served | linear dynamics | linear follow | served / linear | episodes beating linear | bar |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    met = 0
    for index, r in have.items():
        t, lh = _test(r), _long(r)
        best_name = min(("one-stage", "two-stage"), key=lambda m: t[m]["keypoints"]["mean"])
        best, lin = t[best_name]["keypoints"]["mean"], t["linear-dynamics"]["keypoints"]["mean"]
        served = _served(r)
        mine, lin_l, follow = (lh[m]["mean_over_steps"] for m in (served, "linear-dynamics", "linear-follow"))
        paired = next(iter(r["long_horizon_paired"].values()))[served]["linear-dynamics"]
        ok = best < lin and mine <= LINEAR_BAR * lin_l and mine < follow and 2 * paired["wins"] > paired["episodes"]
        met += ok
        lines.append(f"| {index} | {task(index).action.name.lower()} | {best_name} {_mm(best)} | {_mm(lin)} | "
                     f"{_ratio(best / lin)} | {served} | {_mm(mine)} | {_mm(lin_l)} | {_mm(follow)} | "
                     f"{mine / lin_l:.2f} | {paired['wins']}/{paired['episodes']} | "
                     f"{'met' if ok else 'not met'} |")  # fmt: skip
    lines.append("")
    if have:
        lines.append(f"The bar is met on {met} of the {len(have)} tasks evaluated against the linear baselines.")
    if missing:
        lines.append(f"Not evaluated against them (their reports predate the linear baselines, and the training "
                     f"data they need is not kept): task{'s' if len(missing) > 1 else ''} "
                     f"{', '.join(map(str, missing))}.")  # fmt: skip
    return [*lines, ""]


def _budget_record(root: Path, index: int) -> dict | None:
    """A published task's ``budget.json`` (None without one)."""
    path = models_dir(root, index) / BUDGET_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _budget(root: Path, index: int) -> str:
    b = _budget_record(root, index)
    if b is None:
        return "see the task's README"
    counts = b.get("trajectories", {})
    epochs = b.get("epochs", {})
    core = b.get("core_seconds", b.get("cpu_seconds"))  # cpu_seconds: its older name, same sum
    return (
        f"{'/'.join(str(counts.get(s, '?')) for s in ('train', 'valid', 'test'))} traj., "
        f"epochs {'/'.join(str(epochs.get(k, '?')) for k in ('ppm_h1', 'ppm_h5', 'apm_h1', 'apm_h5'))}, "
        + (f"{core / 3600:.1f} core-h" if core is not None else "time: see the task's README")
    )


def stale_tasks(root: Path, indices: list[int]) -> list[int]:
    """The published tasks not made with bagdyn zoo's default models and budget. A task made with them at
    another PPM epoch cap (:func:`ppm_budgets`) is not behind them: the summary names it with its cap."""
    budgets = ppm_budgets(root, indices)
    return [
        i
        for i in indices
        if not published_with(root, i, replace(DEFAULT, ppm_epochs=budgets.get(i, DEFAULT.ppm_epochs)))
    ]


def other_counts(root: Path, indices: list[int]) -> dict[int, str]:
    """The published tasks trained on other trajectory counts than the zoo's default, with theirs (train/valid/test)."""
    default = DEFAULT.split_counts
    found = {}
    for index in indices:
        counts = (_budget_record(root, index) or {}).get("trajectories", {})
        if counts and counts != default:
            found[index] = "/".join(str(counts.get(s, "?")) for s in default)
    return found


def ppm_budgets(root: Path, indices: list[int]) -> dict[int, int]:
    """The published tasks whose PPMs had another epoch cap than the zoo's default, with theirs."""
    found = {}
    for index in indices:
        record = read_manifest(bundle_dir(root, index))["modules"].get("ppm_h1", {}).get("config", {})
        epochs = record.get("max_epochs")
        if epochs is not None and epochs != DEFAULT.ppm_epochs:
            found[index] = int(epochs)
    return found


def recipe_changes(root: Path, index: int, base: dict[str, Any] | None = None, module: str = "ppm") -> dict[str, Any]:
    """The settings in which a published task's PPM (h=1), or APM with ``module="apm"``, differs from the
    zoo's default recipe of that module, or from ``base`` (:func:`recipe_difference`). An unreadable record
    differs in everything: ``{"config": None}``."""
    record = read_manifest(bundle_dir(root, index))["modules"].get(f"{module}_h1", {}).get("config", {})
    try:
        return recipe_difference(record, base, module)
    except (ValueError, TypeError):  # ConfigError is a ValueError
        return {"config": None}


def _chosen_recipe(root: Path, index: int) -> dict[str, Any] | None:
    """The recipe a published task's ablation chose (its chosen config), or None where it has none."""
    path = models_dir(root, index) / ABLATION_DIR / CHOSEN_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _recipe(root: Path, indices: list[int]) -> str:
    stale = stale_tasks(root, indices)
    text = (f"Training settings: {len(indices) - len(stale)} of {len(indices)} tasks were made with the default "
            "models and budget of `bagdyn zoo` (`training/configs/`, `bagdyn zoo --help`)")  # fmt: skip
    counts = other_counts(root, indices)
    if counts:
        text = (f"{text}, on {'/'.join(map(str, DEFAULT.counts))} trajectories but for "
                + ", ".join(f"task {i} ({c})" for i, c in counts.items()))  # fmt: skip
    budgets = ppm_budgets(root, indices)
    if budgets:
        text = (f"{text}, with a PPM epoch cap of {DEFAULT.ppm_epochs} but for "
                + ", ".join(f"task {i} ({e})" for i, e in budgets.items()))  # fmt: skip
    if not stale:
        return text + "."
    # A zoo run with --ablate trains its PPMs with the variant the task's validation split chose.
    chosen = [i for i in stale if (models_dir(root, i) / ABLATION_DIR / "ablation.json").is_file()]
    other = [i for i in stale if i not in chosen]
    changes = {i: recipe_changes(root, i) for i in other}
    changed = [i for i in other if changes[i] and changes[i] != {"config": None}]
    # An APM trained otherwise (`bagdyn zoo --apm-config`) makes a task stale too, whatever its PPMs.
    apm = {i: recipe_changes(root, i, module="apm") for i in stale}
    apm_changed = [i for i in stale if apm[i] and apm[i] != {"config": None}]
    behind = [i for i in other if i not in changed and i not in apm_changed]
    parts = []
    if chosen:
        # A task may have been trained again on its variant with more changed (the zoo's --ppm-config).
        recipes = {i: _chosen_recipe(root, i) for i in chosen}
        on_top = {i: recipe_changes(root, i, r) if r is not None else {} for i, r in recipes.items()}
        named = [f"{i} (with {settings_text(on_top[i])})" if on_top[i] else str(i) for i in chosen]
        parts.append(f"PPMs of the variant their own ablation chose (`models/task<N>/{ABLATION_DIR}/`): "
                     f"task{'s' if len(chosen) > 1 else ''} {', '.join(named)}")  # fmt: skip
    if changed:
        parts.append(
            "PPMs of the default recipe with other settings: "
            + ", ".join(f"task {i} ({settings_text(changes[i])})" for i in changed)
        )
    if apm_changed:
        parts.append(
            "APMs of the default recipe with other settings: "
            + ", ".join(f"task {i} ({settings_text(apm[i])})" for i in apm_changed)
        )
    if behind:
        parts.append(f"not trained with them (yet): task{'s' if len(behind) > 1 else ''} {', '.join(map(str, behind))}")
    return text + "; " + "; ".join(parts) + "."


def markdown(root: Path, all_results: dict[int, dict]) -> str:
    lines = [
        "# The model zoo",
        "",
        f"{len(all_results)} of 20 tasks published (bundles in `{'ros_ws/src/bag_dynamics_predictor/bundles'}`, "
        "reports and test bags in `models/task<N>/`), made by `bagdyn zoo` (or `scripts/make_bundle.sh`, the "
        "same stages). Errors are mean keypoint errors per frame in mm on each task's test split; 60 steps is "
        "the mean over steps 1-60 of a rollout from frame 0 (at rest, so the velocity baselines equal "
        "zero-motion there). Baselines beside every figure: zero-motion and damped constant velocity (fitted "
        "on the task's training split). Budget: trajectories per split, epochs of the four runs (PPM h=1, h=5, "
        "APM h=1, h=5) and core-hours (the wall time of every stage, each holding one core).",
        "",
        _recipe(root, list(all_results)),
        "",
        "## The paper's three questions",
        "",
        *_questions(all_results),
        "",
        "## Every task",
        "",
        "| task | action | stiffness | single: zero | damped | one-stage | two-stage | best / zero | "
        "60 steps: zero | one-stage | two-stage | mixed-horizon | mixed / zero | budget |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for index, r in all_results.items():
        t, lh = _test(r), _long(r)
        s = {m: t[m]["keypoints"]["mean"] for m in SINGLE}
        best = min(s["one-stage"], s["two-stage"])
        long = {m: lh[m]["mean_over_steps"] for m in LONG}
        lines.append(
            f"| {index} | {task(index).action.name.lower()} | {task(index).stiffness} | "
            + " | ".join(_mm(s[m]) for m in SINGLE)
            + f" | {best / s['zero-motion']:.2f} | "
            + " | ".join(_mm(long[m]) for m in ("zero-motion", "one-stage", "two-stage", "mixed-horizon"))
            + f" | {long['mixed-horizon'] / long['zero-motion']:.2f} | {_budget(root, index)} |"
        )
    lines += [
        "",
        *_linear_section(all_results),
        "## Figures",
        "",
        "Linear dynamics and linear follow are drawn over the tasks whose reports have them.",
        "",
        "![single step per split](zoo_single_step_per_split.png)",
        "",
        "![single step per stiffness](zoo_single_step_per_stiffness.png)",
        "",
        "![long horizon per action](zoo_long_horizon_per_action.png)",
        "",
    ]
    return "\n".join(lines)


def _bars(ax: Any, groups: dict[str, dict[str, list[float]]], ylabel: str) -> None:
    names = list(groups)
    models = [m for m in (*SINGLE, "linear-dynamics") if any(m in groups[g] for g in names)]
    width = 0.8 / len(models)
    for i, model in enumerate(models):
        values = [np.array(groups[g].get(model, [np.nan])) * 1000 for g in names]
        means = [np.nanmean(v) for v in values]
        spread = [np.nanstd(v) for v in values]
        x = np.arange(len(names)) + (i - (len(models) - 1) / 2) * width
        ax.bar(x, means, width, yerr=spread, capsize=3, label=model, color=COLOURS[model])
    ax.set_xticks(np.arange(len(names)), [f"{g}\n({len(groups[g]['zero-motion'])} tasks)" for g in names])
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)


def plot(out: Path, all_results: dict[int, dict]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    per_split: dict[str, dict[str, list[float]]] = {}
    per_stiffness: dict[str, dict[str, list[float]]] = {}
    for index, r in all_results.items():
        for split, models in r["single_step"].items():
            for m in (*SINGLE, "linear-dynamics"):
                if m in models:
                    per_split.setdefault(split, {}).setdefault(m, []).append(models[m]["keypoints"]["mean"])
        for m in (*SINGLE, "linear-dynamics"):
            if m in _test(r):
                per_stiffness.setdefault(task(index).stiffness, {}).setdefault(m, []).append(
                    _test(r)[m]["keypoints"]["mean"]
                )
    for name, groups, title in (
        ("per_split", per_split, "Single-step error per split (bars: spread over tasks)"),
        ("per_stiffness", per_stiffness, "Single-step error per stiffness (test)"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4))
        if groups:
            _bars(ax, groups, "mean keypoint error (mm)")
        ax.set_title(title, fontsize=10)
        path = out / f"zoo_single_step_{name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    actions: dict[str, dict[str, list[list[float]]]] = {}
    for r in all_results.values():
        for action, models in r["long_horizon"].items():
            for m in (*LONG, *LINEAR):
                if m in models:
                    actions.setdefault(action, {}).setdefault(m, []).append(models[m]["keypoints_mean"])
    fig, axes = plt.subplots(1, max(1, len(actions)), figsize=(4 * max(1, len(actions)), 3.6), squeeze=False)
    for ax, (action, models) in zip(axes[0], sorted(actions.items()), strict=False):
        for m in (*LONG, *LINEAR):
            if m not in models:
                continue
            curves = np.array(models[m]) * 1000
            steps = np.arange(1, curves.shape[1] + 1)
            label = m if m not in LINEAR else f"{m} ({len(models[m])} tasks)"
            ax.plot(steps, curves.mean(0), "--" if m in LINEAR else "-", label=label, color=COLOURS[m])
            if m not in LINEAR:
                ax.fill_between(steps, curves.min(0), curves.max(0), color=COLOURS[m], alpha=0.15)
        ax.set_title(f"{action} ({len(models['two-stage'])} tasks; bands: min-max)", fontsize=9)
        ax.set_xlabel("step (0.1 s)")
        ax.set_ylabel("mean keypoint error (mm)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "zoo_long_horizon_per_action.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [*paths, path]


def write_summary(root: Path | str) -> Path:
    """Write ``models/README.md`` and the three figures from every published task."""
    root = Path(root)
    out = root / MODELS
    out.mkdir(parents=True, exist_ok=True)
    all_results = load_results(root)
    plot(out, all_results)
    return write_text(out / SUMMARY, markdown(root, all_results))

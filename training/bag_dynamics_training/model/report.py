"""Evaluate a bundle on dataset bags and write a report a person reads."""

from __future__ import annotations

import json
from pathlib import Path

from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.evaluate import evaluate


def evaluate_bundle_on_bags(bundle_path: Path | str, splits: dict[str, list[Path]], out: Path | str,
                            *, steps: int = 60) -> Path:  # fmt: skip
    bundle = load_bundle(bundle_path)
    episodes = {}
    for split, bags in splits.items():
        episodes[split] = []
        for bag in bags:
            contents = load_episodes(bag)
            if contents.spec != bundle.spec:
                raise DatasetError(f"{bag}: its keypoint spec is not the bundle's ({bundle.path})")
            episodes[split] += contents.episodes
    out = Path(out)
    results = evaluate(bundle.predictor, bundle.spec, episodes, out, steps=steps,
                       title=f"task {bundle.task_index}")  # fmt: skip
    (out / "report.md").write_text(markdown(results, bundle.manifest))
    return out


def markdown(results: dict, manifest: dict) -> str:
    task = manifest["task"]
    lines = [
        f"# Evaluation: task {task['index']} ({task['stem']})",
        "",
        "Mean keypoint error per frame in millimetres (mean ± std over frames); zero-motion predicts no change.",
        "",
        "## Single step",
        "",
        "| split | zero-motion | one-stage | two-stage |",
        "|---|---|---|---|",
    ]
    for split, models in results["single_step"].items():
        cells = [f"{models[m]['keypoints']['mean'] * 1000:.2f} ± {models[m]['keypoints']['std'] * 1000:.2f}"
                 for m in ("zero-motion", "one-stage", "two-stage")]  # fmt: skip
        lines.append(f"| {split} | " + " | ".join(cells) + " |")
    lines += ["", "## Long horizon (keypoints, mm, at steps 1 / 5 / 20 / last)", "",
              "| action | model | 1 | 5 | 20 | last |", "|---|---|---|---|---|---|"]  # fmt: skip
    for action, models in results["long_horizon"].items():
        for model, r in models.items():
            mean = r["keypoints_mean"]
            picks = [mean[i] * 1000 if i < len(mean) else float("nan") for i in (0, 4, 19)] + [mean[-1] * 1000]
            lines.append(f"| {action} | {model} | " + " | ".join(f"{v:.2f}" for v in picks) + " |")
    training = {name: {k: v for k, v in s.items() if k not in ("bags", "content_keys")}
                for name, s in manifest.get("training", {}).items()}  # fmt: skip
    if training:
        lines += ["", "## Training", "", "```json", json.dumps(training, indent=1), "```", ""]
    return "\n".join(lines)

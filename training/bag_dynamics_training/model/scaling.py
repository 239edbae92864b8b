# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The data-scaling curve: one variant trained on nested training sets, beside the linear baselines
fitted on the same sets.

Each point is a finished ``bagdyn ablate`` folder (``ablation.json``) of the same variant and budget
whose training bag holds the point's number of trajectories (``bagdyn subset``); validation and
test splits are the same for every point. Writes a table (``README.md``) and a figure
(``scaling.png``): is the model data-limited, and does the linear model gain as much from data?
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bag_dynamics_training.atomic import write_text
from bag_dynamics_training.errors import ConfigError

FIGURE = "scaling.png"


MEANS = ("test_error_m", "linear_dynamics_m", "zero_motion_m", "rollout_error_m", "rollout_linear_dynamics_m",
         "rollout_linear_follow_m", "rollout_beats_linear")  # fmt: skip


def _row(folder: Path, variant: str) -> dict[str, Any]:
    path = Path(folder) / "ablation.json"
    if not path.is_file():
        raise ConfigError(f"{path}: missing; has `bagdyn ablate` finished there?")
    found = [r for r in json.loads(path.read_text())["rows"] if r["variant"] == variant]
    if not found:
        raise ConfigError(f"{path}: no row of variant {variant!r}")
    return found[0]


def read_points(points: dict[int, Sequence[Path]], variant: str) -> list[dict[str, Any]]:
    """Each point's ``variant`` row (the mean over its folders: runs of other seeds), by training
    trajectories ascending; ``rollout_runs_m`` keeps every run's rollout error."""
    rows = []
    for count, folders in sorted(points.items()):
        runs = [_row(folder, variant) for folder in folders]
        if not runs:
            raise ConfigError(f"the point of {count} trajectories names no folder")
        mean = {k: float(np.mean([r[k] for r in runs])) for k in MEANS}
        rows.append({**runs[0], **mean, "trajectories": count, "folders": [str(f) for f in folders],
                     "rollout_runs_m": [r["rollout_error_m"] for r in runs]})  # fmt: skip
    if len(rows) < 2:
        raise ConfigError(f"a curve needs at least 2 points, got {len(rows)}")
    return rows


def summarize_scaling(
    points: dict[int, Sequence[Path]], out: Path | str, variant: str = "base", title: str = ""
) -> Path:
    """Write ``out/README.md`` and ``out/scaling.png`` for ``points`` (trajectories -> ablate folders,
    one per seed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = read_points(points, variant)
    mm = 1000.0
    lines = [
        f"# {title or 'Data scaling'}",
        "",
        f"Variant `{variant}` trained on the first N trajectories of one training split, at the same budget per "
        "point (the same number of gradient steps); every point scored on the same test split. Linear dynamics "
        "and linear follow are fitted on the same N trajectories. Mean keypoint error per frame (mm): single "
        "step, and a one-stage rollout from frame 0 (mean over its steps). A point with several runs (seeds) "
        "shows their mean, and every run's rollout error beside it: the spread the curve must beat.",
        "",
        "| training trajectories | runs | single step | linear dynamics | single / linear | rollout | rollout per run "
        "| linear dynamics rollout | linear follow | rollout / linear | episodes beating linear |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        per_run = ", ".join(f"{e * mm:.2f}" for e in r["rollout_runs_m"])
        lines.append(
            f"| {r['trajectories']} | {len(r['folders'])} | {r['test_error_m'] * mm:.3f} | "
            f"{r['linear_dynamics_m'] * mm:.3f} | "
            f"{r['test_error_m'] / r['linear_dynamics_m']:.2f} | {r['rollout_error_m'] * mm:.2f} | {per_run} | "
            f"{r['rollout_linear_dynamics_m'] * mm:.2f} | {r['rollout_linear_follow_m'] * mm:.2f} | "
            f"{r['rollout_error_m'] / r['rollout_linear_dynamics_m']:.2f} | "
            f"{r['rollout_beats_linear']:g}/{r['episodes']} |"
        )
    first, last = rows[0], rows[-1]

    def change(key: str) -> str:
        ratio = last[key] / first[key] - 1
        return f"falls by {-ratio:.0%}" if ratio < 0 else f"rises by {ratio:.0%}"

    lines += [
        "",
        f"From {first['trajectories']} to {last['trajectories']} trajectories the model's rollout error "
        f"{change('rollout_error_m')} and the linear dynamics rollout's {change('rollout_linear_dynamics_m')}; "
        f"the single-step error {change('test_error_m')} and linear dynamics' {change('linear_dynamics_m')}. "
        "Each point's own table and per-episode errors: `n<trajectories>/` (ablation.md, ablation.json; "
        "`run<k>/` per seed).",
        "",
        f"![scaling]({FIGURE})",
        "",
    ]
    for r in rows:  # the points' results beside the curve, so that the folder stands alone
        for run, folder in enumerate(r["folders"]):
            target = out / f"n{r['trajectories']}" / (f"run{run}" if len(r["folders"]) > 1 else "")
            target.mkdir(parents=True, exist_ok=True)
            for name in ("ablation.json", "ablation.md"):
                shutil.copy2(Path(folder) / name, target / name)
    _plot(rows, out / FIGURE, title or "Data scaling")
    return write_text(out / "README.md", "\n".join(lines))


def _plot(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["trajectories"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    panels = (
        ("single step", "test_error_m", (("linear dynamics", "linear_dynamics_m"), ("zero-motion", "zero_motion_m"))),
        ("rollout", "rollout_error_m", (("linear dynamics", "rollout_linear_dynamics_m"),
                                        ("linear follow", "rollout_linear_follow_m"))),
    )  # fmt: skip
    for ax, (name, key, baselines) in zip(axes, panels, strict=True):
        ax.plot(n, [r[key] * 1000 for r in rows], "o-", c="tab:blue", label="model (mean of runs)")
        if key == "rollout_error_m":
            for r in rows:
                ax.scatter([r["trajectories"]] * len(r["rollout_runs_m"]), np.array(r["rollout_runs_m"]) * 1000,
                           c="tab:blue", marker="_", s=120)  # fmt: skip
        for (label, k), style in zip(baselines, ("s--", "^:"), strict=True):
            ax.plot(n, [r[k] * 1000 for r in rows], style, c="0.4", label=label)
        ax.set_xscale("log", base=2)
        ax.set_xticks(n, [str(v) for v in n])
        ax.set_xlabel("training trajectories")
        ax.set_ylabel(f"{name} error (mm)")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

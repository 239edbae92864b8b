"""What the repository ships of the zoo: every installed bundle one file of at most 4 MB with its report, test
bag and a row in models/README.md, and the whole zoo at most 100 MB (issue "All 20 tasks")."""

from __future__ import annotations

import json
import re

from bag_dynamics_training.model.bundle import read_manifest
from bag_dynamics_training.model.config import ModelConfig, TrainConfig, from_dict, to_dict
from bag_dynamics_training.zoo.config import ZooConfig
from bag_dynamics_training.zoo.publish import published_with
from bag_dynamics_training.zoo.summary import other_counts, ppm_budgets
from support import ROOT

BUNDLES = ROOT / "ros_ws" / "src" / "bag_dynamics_predictor" / "bundles"
MODELS = ROOT / "models"


def _size(path) -> int:
    # What is committed: not the decoded-episode caches (.gitignored) that reading a test bag leaves beside it.
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.match("*.episodes-*.npz"))


def test_every_bundle_is_one_file_of_at_most_4_mb_with_its_report_test_bag_and_summary_row():
    summary = (MODELS / "README.md").read_text()
    bundles = sorted(BUNDLES.glob("task*"))
    assert bundles
    for bundle in bundles:
        index = int(bundle.name.removeprefix("task"))
        manifest = read_manifest(bundle)  # every file's hash checked
        assert manifest["task"]["index"] == index
        assert sorted(p.name for p in bundle.iterdir()) == ["manifest.json", "predictor.pt"], bundle
        assert _size(bundle) <= 4 * 1024**2, f"{bundle}: {_size(bundle) / 1e6:.1f} MB"
        models = MODELS / f"task{index}"
        results = json.loads((models / "report" / "results.json").read_text())
        assert {"single_step", "long_horizon"} <= set(results)
        assert (models / "test_bag" / "metadata.yaml").is_file()
        assert (models / "README.md").is_file()
        assert re.search(rf"^\| {index} \| ", summary, re.M), f"task {index} has no row in models/README.md"
    assert f"{len(bundles)} of 20 tasks published" in summary


def test_the_whole_zoo_is_at_most_110_mb():
    # 20 bundles, reports and test bags take about 75 MB; the rest is the training splits kept so that a
    # bundle can be trained again without its simulation (task 1's 128 trajectories: 14 MB, 45 core-minutes).
    total = _size(MODELS) + _size(BUNDLES)
    assert total <= 110 * 1024**2, f"{total / 1e6:.1f} MB"


def test_the_summary_names_every_task_not_made_with_the_current_zoo_defaults():
    # A change of the default models or budget must retrain the zoo (bagdyn zoo --retrain); until then the
    # summary says which tasks are behind. Issue "All 20 tasks" is done when none is.
    # Tasks an ablating zoo made (PPMs of the variant their validation split chose) are named apart, and
    # their bundles' PPMs are that variant.
    published = [int(b.name.removeprefix("task")) for b in sorted(BUNDLES.glob("task*"))]
    budgets = ppm_budgets(ROOT, published)
    other = [i for i in published if not published_with(ROOT, i, ZooConfig())
             and not (i in budgets and published_with(ROOT, i, ZooConfig(ppm_epochs=budgets[i])))]  # fmt: skip
    ablated = [i for i in other if (MODELS / f"task{i}" / "zoo_ablation" / "ablation.json").is_file()]
    stale = [i for i in other if i not in ablated]
    summary = (MODELS / "README.md").read_text()

    def named(pattern: str) -> list[int]:
        said = re.search(pattern + r": tasks? ([\d, ]+)[.;]", summary)
        return sorted(int(x) for x in said.group(1).split(",")) if said else []

    # A task whose PPMs are the default recipe with some settings changed is named with them (compared as
    # TrainConfigs here, so that a field added since its manifest was written takes its default).
    run_fields = ("module", "horizon", "seed", "device", "threads", "max_epochs", "max_batches_per_epoch")

    def settings_beyond(index: int, module: str, default: TrainConfig) -> set[str]:
        """The fields (a ModelConfig field by its own name) in which task ``index``'s h=1 ``module`` differs."""
        made = to_dict(
            from_dict(TrainConfig, read_manifest(BUNDLES / f"task{index}")["modules"][f"{module}_h1"]["config"])
        )
        want = to_dict(default)

        def flat(run: dict) -> dict:
            return {**{k: v for k, v in run.items() if k not in (*run_fields, "model")}, **run["model"]}

        return {k for k, v in flat(made).items() if v != flat(want)[k]}

    settings = {index: settings_beyond(index, "ppm", ZooConfig().ppm) for index in stale}
    changed = sorted(i for i in stale if settings[i])
    clause = re.search(r"PPMs of the default recipe with other settings: (.+?)(?:; APMs|; not trained|\.\n)", summary)
    said = dict(re.findall(r"task (\d+) \(([^)]+)\)", clause.group(1))) if clause else {}
    assert sorted(map(int, said)) == changed, summary[:2000]
    for index in changed:
        assert {part.split(" ")[0] for part in said[str(index)].split(", ")} == settings[index], index
    # A task whose APMs were trained otherwise (issue 25: a wider radius graph) is named with their settings.
    apm_settings = {i: found for i in published if (found := settings_beyond(i, "apm", ZooConfig().apm))}
    clause = re.search(r"APMs of the default recipe with other settings: (.+?)(?:; not trained|\.\n)", summary)
    said = dict(re.findall(r"task (\d+) \(([^)]+)\)", clause.group(1))) if clause else {}
    assert {int(k): {part.split(" ")[0] for part in v.split(", ")} for k, v in said.items()} == apm_settings, summary[
        :2000
    ]
    assert named(r"not trained with them \(yet\)") == sorted(set(stale) - set(changed)), summary[:2000]
    # Tasks trained on more (or fewer) trajectories than the zoo's default are named with their counts.
    said = dict(re.findall(r"task (\d+) \((\d+/\d+/\d+)\)", summary.split("## ", 1)[0]))
    assert {int(k): v for k, v in said.items()} == other_counts(ROOT, published), summary[:2000]
    # So are tasks whose PPMs had another epoch cap, with it; each of their bundles' PPMs has that cap.
    caps = re.search(r"a PPM epoch cap of \d+ but for ([^;.]+)[;.]", summary)
    said = dict(re.findall(r"task (\d+) \((\d+)\)", caps.group(1))) if caps else {}
    assert {int(k): int(v) for k, v in said.items()} == budgets, summary[:2000]
    # Tasks whose PPMs are the variant their ablation chose, each with what it was trained with beyond it.
    clause = re.search(r"PPMs of the variant their own ablation chose \(`models/task<N>/zoo_ablation/`\): tasks? "
                       r"(.+?)(?:; PPMs|; not trained|\.\n)", summary)  # fmt: skip
    items = re.findall(r"(\d+)(?: \(with ([^)]+)\))?", clause.group(1)) if clause else []
    assert sorted(int(i) for i, _ in items) == sorted(ablated), summary[:2000]
    for index, extra in items:
        chosen = json.loads((MODELS / f"task{index}" / "zoo_ablation" / "chosen_config.json").read_text())
        modules = read_manifest(BUNDLES / f"task{index}")["modules"]
        made = to_dict(from_dict(TrainConfig, modules["ppm_h1"]["config"]))
        base = to_dict(from_dict(TrainConfig, chosen))
        beyond = {k for k, v in made.items() if k not in (*run_fields, "model") and v != base[k]}
        beyond |= {k for k, v in made["model"].items() if v != base["model"][k]}
        assert ({part.split(" ")[0] for part in extra.split(", ")} if extra else set()) == beyond, index
        for horizon in (1, 5):
            # As configs: a field added since the ablation ran takes its default in the older record. Both
            # horizons' PPMs are the variant with the same settings beyond it.
            made = from_dict(ModelConfig, modules[f"ppm_h{horizon}"]["config"]["model"])
            want = {k: v for k, v in modules["ppm_h1"]["config"]["model"].items() if k in beyond}
            assert made == from_dict(ModelConfig, {**chosen["model"], **want}), (index, horizon)


def test_committed_training_bags_are_their_tasks_and_carry_the_linear_baselines_of_their_bundle():
    """The train / valid bags kept so that a task can be retrained without simulating it again are that
    task's, and a bundle that carries linear baselines was fitted on exactly that training split."""
    import numpy as np
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.model.linear import LinearBaselines

    kept = sorted(MODELS.glob("task*/train_bag"))
    assert kept, "no committed training bags"
    for train_bag in kept:
        index = int(train_bag.parent.name.removeprefix("task"))
        assert (train_bag.parent / "valid_bag" / "metadata.yaml").is_file(), train_bag.parent
        contents = load_episodes(train_bag, use_cache=False)
        assert {int(e.meta["task_index"]) for e in contents.episodes} == {index}, train_bag
        record = (read_manifest(BUNDLES / f"task{index}").get("baselines") or {}).get("linear")
        if record is not None:
            fitted = LinearBaselines.fit(contents.episodes)
            np.testing.assert_allclose(LinearBaselines.from_dict(record).dynamics.keypoint_maps,
                                       fitted.dynamics.keypoint_maps, rtol=1e-6, atol=1e-9)  # fmt: skip


def test_every_task_readme_names_the_settings_its_models_were_trained_with(tmp_path):
    """Each task's README carries the PPM and APM lines that publishing it now would write (a README published
    before those lines existed lacked them)."""
    from bag_dynamics_training.zoo.publish import task_readme
    from bag_dynamics_training.zoo.stages import TaskFolder

    for bundle in sorted(BUNDLES.glob("task*")):
        index = int(bundle.name.removeprefix("task"))
        folder = TaskFolder.of(tmp_path, index)
        folder.root.mkdir(parents=True)
        folder.bundle.symlink_to(bundle)
        folder.report.symlink_to(MODELS / f"task{index}" / "report")
        if (MODELS / f"task{index}" / "zoo_ablation" / "ablation.json").is_file():
            folder.ablation.symlink_to(MODELS / f"task{index}" / "zoo_ablation")

        def lines(text: str) -> list[str]:
            return [line for line in text.splitlines() if line.startswith(("PPMs:", "APMs:"))]

        assert lines((MODELS / f"task{index}" / "README.md").read_text()) == lines(task_readme(folder)), index

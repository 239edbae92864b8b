"""The zoo summary's and the task README's account of how each task was trained, on copies of committed
bundles: a task whose PPMs are the default recipe, or its ablation's variant, with other settings is named with
those settings, not as behind the defaults."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from bag_dynamics_training.zoo.publish import ABLATION_DIR, BUNDLES, MODELS, task_readme
from bag_dynamics_training.zoo.stages import TaskFolder
from bag_dynamics_training.zoo.summary import _chosen_recipe, _recipe, recipe_changes
from support import ROOT


def _copy_task(root: Path, index: int, module: str = "ppm", **changes: object) -> None:
    """Task ``index``'s committed bundle and report under ``root``, its PPMs' (or APMs') recorded configs
    changed (the weights are not read: the summary reads what the manifest says they were trained with)."""
    target = root / BUNDLES / f"task{index}"
    if not target.exists():  # a second call changes the same copy further
        shutil.copytree(ROOT / MODELS / f"task{index}" / "report", root / MODELS / f"task{index}" / "report")
        shutil.copytree(ROOT / BUNDLES / f"task{index}", target)
    path = target / "manifest.json"
    manifest = json.loads(path.read_text())
    for horizon in (1, 5):
        config = manifest["modules"][f"{module}_h{horizon}"]["config"]
        for key, value in changes.items():
            if key in config["model"]:
                config["model"][key] = value
            else:
                config[key] = value
    path.write_text(json.dumps(manifest))


def test_a_default_recipe_task_has_no_changes_and_a_changed_one_names_its_settings(tmp_path):
    _copy_task(tmp_path, 2)
    _copy_task(tmp_path, 13, first_step_weight=8.0, core_node=[128, 64])
    assert recipe_changes(tmp_path, 2) == {}
    assert recipe_changes(tmp_path, 13) == {"first_step_weight": 8.0, "core_node": [128, 64]}
    text = _recipe(tmp_path, [2, 13])
    assert "1 of 2 tasks were made with the default models" in text, text
    assert "PPMs of the default recipe with other settings: task 13 (first_step_weight 8.0, core_node 128x64)" in text
    assert "not trained with them" not in text, text


def test_the_budget_is_not_a_recipe_change_and_an_unreadable_record_is_behind_the_defaults(tmp_path):
    _copy_task(tmp_path, 3, max_epochs=5, seed=3)
    assert recipe_changes(tmp_path, 3) == {}
    _copy_task(tmp_path, 2, no_such_field=1)
    assert recipe_changes(tmp_path, 2) == {"config": None}
    text = _recipe(tmp_path, [2, 3])
    assert "not trained with them (yet): tasks 2, 3." in text, text


def test_a_patience_other_than_the_zoos_is_a_recipe_change(tmp_path):
    # The zoo never sets patience, so no other line of the summary would say a task stopped early otherwise.
    _copy_task(tmp_path, 3, patience=20)
    assert recipe_changes(tmp_path, 3) == {"patience": 20}


@pytest.mark.parametrize("index", [4, 5])
def test_committed_recipe_changes_are_what_their_manifests_say(index):
    """Tasks 4 and 5 have double-width PPMs (their ablations chose them)."""
    changes = recipe_changes(ROOT, index)
    assert changes["core_node"] == [128, 64] and changes["encoder_node"] == [64, 64], changes


def test_committed_task_1_has_the_default_widths_with_its_recipes_settings():
    # Its ablation's double-width PPMs were replaced by the default widths at the full budget (models/task1/HISTORY.md).
    assert recipe_changes(ROOT, 1) == {"first_step_weight": 32.0, "edge_radius": 0.125}
    assert "task 1 (first_step_weight 32.0, edge_radius 0.125)" in (ROOT / MODELS / "README.md").read_text()


def test_committed_task_13_weighs_its_first_step_32_and_the_summary_says_so():
    assert recipe_changes(ROOT, 13) == {"first_step_weight": 32.0}
    assert "task 13 (first_step_weight 32.0)" in (ROOT / MODELS / "README.md").read_text()


def test_a_ratio_next_to_its_bar_keeps_the_digit_that_tells_the_side():
    from bag_dynamics_training.zoo.summary import _ratio

    assert (_ratio(0.9990), _ratio(1.0040), _ratio(0.97), _ratio(1.0261)) == ("0.999", "1.004", "0.97", "1.03")


def test_a_task_trained_again_on_its_ablations_variant_is_named_with_what_it_changed_beside(tmp_path):
    # Task 4's PPMs are the double width its ablation chose, nothing else; weighed here as task 1's are.
    _copy_task(tmp_path, 4, first_step_weight=8.0)
    shutil.copytree(ROOT / MODELS / "task4" / ABLATION_DIR, tmp_path / MODELS / "task4" / ABLATION_DIR)
    assert recipe_changes(tmp_path, 4, _chosen_recipe(tmp_path, 4)) == {"first_step_weight": 8.0}
    text = _recipe(tmp_path, [4])
    assert (
        "PPMs of the variant their own ablation chose (`models/task<N>/zoo_ablation/`): task 4 (with "
        "first_step_weight 8.0)." in text
    ), text


def _zoo_folder(root: Path, index: int, ablation: bool, module: str = "ppm", **changes: object) -> TaskFolder:
    """A zoo task folder holding task ``index``'s committed bundle (its PPMs' records changed) and report."""
    _copy_task(root / "published", index, module, **changes)
    folder = TaskFolder.of(root / "zoo", index)
    shutil.copytree(root / "published" / BUNDLES / f"task{index}", folder.bundle)
    shutil.copytree(ROOT / MODELS / f"task{index}" / "report", folder.report)
    if ablation:
        shutil.copytree(ROOT / MODELS / f"task{index}" / ABLATION_DIR, folder.ablation)
    return folder


def test_the_task_readme_names_the_settings_its_ppms_were_trained_with(tmp_path):
    weighed = task_readme(_zoo_folder(tmp_path / "a", 13, ablation=False))
    assert "PPMs: the zoo's default recipe with first_step_weight 32.0 (`bagdyn zoo --ppm-config`)." in weighed
    assert "PPMs:" not in task_readme(_zoo_folder(tmp_path / "b", 13, ablation=False, first_step_weight=1.0))
    variant = task_readme(_zoo_folder(tmp_path / "c", 4, ablation=True))
    assert (
        "PPMs: the variant `double-latent`, chosen on the validation split among base, double-latent "
        "(`zoo_ablation/ablation.md`).\n" in variant
    ), variant
    more = task_readme(_zoo_folder(tmp_path / "d", 4, ablation=True, first_step_weight=32.0))
    assert "(`zoo_ablation/ablation.md`), with first_step_weight 32.0.\n" in more, more


def test_a_task_whose_apms_were_trained_otherwise_is_named_with_their_settings(tmp_path):
    # Issue 25: a task's radius graph may be wider than the default, APMs and PPMs alike (--apm-config).
    _copy_task(tmp_path, 2, module="apm", edge_radius=0.125)
    _copy_task(tmp_path, 13, first_step_weight=8.0)
    _copy_task(tmp_path, 13, module="apm", edge_radius=0.125)
    _copy_task(tmp_path, 3)
    assert recipe_changes(tmp_path, 2, module="apm") == {"edge_radius": 0.125}
    assert recipe_changes(tmp_path, 3, module="apm") == {} and recipe_changes(tmp_path, 2) == {}
    text = _recipe(tmp_path, [2, 3, 13])
    assert "1 of 3 tasks were made with the default models" in text, text
    assert "PPMs of the default recipe with other settings: task 13 (first_step_weight 8.0)" in text, text
    assert (
        "APMs of the default recipe with other settings: task 2 (edge_radius 0.125), task 13 (edge_radius 0.125)"
        in (text)
    ), text
    assert "not trained with them" not in text, text
    readme = task_readme(_zoo_folder(tmp_path / "zoo", 2, ablation=False, module="apm", edge_radius=0.125))
    assert "APMs: the zoo's default recipe with edge_radius 0.125 (`bagdyn zoo --apm-config`)." in readme, readme
    assert "APMs:" not in task_readme(_zoo_folder(tmp_path / "zoo3", 3, ablation=False))

"""The committed planning reports (models/task<N>/planning*/) say what their results say: each report is
what ``bagdyn plan`` writes from its results.json, and every count its README quotes is one the report
holds, every millimetre figure one of the report's or results' (a README written by hand cannot drift from
the run behind it)."""

from __future__ import annotations

import json
import re

import pytest
from bag_dynamics_training.planning.experiment import markdown
from support import ROOT

FOLDERS = sorted(p.parent for p in (ROOT / "models").glob("task*/planning*/results.json"))
# "4/6" counts and "39.6 mm" figures; the README's own command line and paths are left out.
COUNTS = re.compile(r"\b\d+/\d+\b")
MILLIMETRES = re.compile(r"\b(\d+\.\d) mm\b")


def _millimetres(value: object) -> set[str]:
    """Every number of a results tree as the reports print millimetres (metres x 1000, one decimal)."""
    if isinstance(value, dict):
        return set().union(*map(_millimetres, value.values())) if value else set()
    if isinstance(value, list):
        return set().union(*map(_millimetres, value)) if value else set()
    if isinstance(value, float):
        return {f"{value * 1000:.1f}", f"{value:.1f}"}
    return set()


def test_there_are_planning_reports_for_a_pushing_and_a_handle_task():
    tasks = {p.parent.name for p in FOLDERS}
    assert {"task1", "task7"} <= tasks, tasks


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_a_planning_report_is_its_results_and_its_readme_quotes_only_them(folder):
    results = json.loads((folder / "results.json").read_text())
    report = (folder / "report.md").read_text()
    assert report == markdown(results), f"{folder}/report.md is not what bagdyn plan writes from results.json"
    assert len(list((folder / "starts").glob("*.json"))) == results["starts"]
    readme = (folder / "README.md").read_text()
    prose = "\n".join(line for line in readme.splitlines() if not line.startswith(("bagdyn", "Made by")))
    missing = sorted(q for q in set(COUNTS.findall(prose)) if q not in report)
    assert not missing, f"{folder}/README.md quotes counts its report does not hold: {missing}"
    known = _millimetres(results) | set(re.findall(r"\d+\.\d", report))
    missing = sorted(q for q in set(MILLIMETRES.findall(prose)) if q not in known)
    assert not missing, f"{folder}/README.md quotes millimetres neither its report nor results hold: {missing}"


BAGS = sorted((ROOT / "models").glob("task*/planning*/starts/*_bag"))


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: f"{p.parents[2].name}/{p.parents[1].name}/{p.name}")
def test_a_committed_start_bag_plays_its_starts_simulation(bag):
    """A committed ``starts/<i>_bag`` opens and holds the start's frames; its chosen plan's last simulated
    frame is the one the start's cost was scored on."""
    import numpy as np
    from bag_dynamics_training.clouds import unpack_keypoints
    from rosbags.highlevel import AnyReader

    folder = bag.parents[1]
    config = json.loads((folder / "results.json").read_text())["config"]
    row = json.loads((folder / "starts" / f"{bag.name[:3]}.json").read_text())
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        last = {}
        for connection, _, raw in reader.messages():
            if connection.topic in ("/planning/goal", "/planning/chosen/simulated"):
                last[connection.topic] = unpack_keypoints(reader.deserialize(raw, connection.msgtype)).positions
    assert counts["/planning/chosen/simulated"] == counts["/planning/chosen/predicted"] == config["steps"] + 1
    cost = float(np.linalg.norm(last["/planning/chosen/simulated"] - last["/planning/goal"], axis=1).mean())
    assert cost == pytest.approx(row["simulated_cost_m"]["chosen"], rel=1e-5)


RESCORES = sorted((ROOT / "models").glob("task*/planning*/rescore/**/rescore.json"))


@pytest.mark.parametrize("path", RESCORES, ids=lambda p: str(p.parent.relative_to(ROOT / "models")))
def test_a_committed_rescoring_report_is_its_results(path):
    """Each ``rescore.md`` is what ``bagdyn rescore`` writes from its ``rescore.json``, whose rows score
    the run's own simulated costs."""
    from bag_dynamics_training.planning.rescore import markdown as rescore_markdown

    results = json.loads(path.read_text())
    assert (path.parent / "rescore.md").read_text() == rescore_markdown(results)
    run = ROOT / results["folder"]
    for row in results["rows"]:
        simulated = json.loads((run / "starts" / f"{row['index']:03d}.json").read_text())["simulated_costs_m"]
        assert row["simulated_cost_m"]["chosen"] == simulated[row["chosen"]]

"""The training package's base dependencies are what the ROS nodes import: with the extras' packages
(MuJoCo, h5py, matplotlib, Ray) unimportable, predictor_node, planner_node and replay import, and a
bundle loads and predicts; every third-party module they import is a declared base dependency."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from xml.etree import ElementTree

import pytest
from support import ROOT, make_bundle

EXTRAS_ONLY = ("mujoco", "h5py", "matplotlib", "ray")
# Import names of the base dependencies, and the ROS side that apt / the ROS wheels provide.
IMPORT_NAMES = {"numpy": "numpy", "torch": "torch", "rosbags": "rosbags", "pyyaml": "yaml", "tqdm": "tqdm"}
# Their rosdep keys, as rosdistro's rosdep/python.yaml names them for Jazzy's Ubuntu 24.04.
ROSDEP_KEYS = {"numpy": "python3-numpy", "torch": "python3-torch", "rosbags": "python3-rosbags-pip",
               "pyyaml": "python3-yaml", "tqdm": "python3-tqdm"}  # fmt: skip
PACKAGE_XML = ROOT / "ros_ws" / "src" / "bag_dynamics_predictor" / "package.xml"

CHILD = """
import importlib.abc, json, sys
BLOCKED = {blocked!r}

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is an extra's package")
        return None

sys.meta_path.insert(0, Block())
before = set(sys.modules)
import numpy as np
from bag_dynamics_predictor import planner_node, predictor_node, replay  # noqa: F401
from bag_dynamics_predictor.rollout_adapter import RolloutAdapter
from bag_dynamics_predictor.warm_up import warm_up
from bag_dynamics_training.model.bundle import load_bundle
seconds = warm_up(RolloutAdapter(load_bundle({bundle!r})))
top = sorted({{m.split(".")[0] for m in set(sys.modules) - before}})
print(json.dumps({{"seconds": seconds, "modules": top}}))
"""


@pytest.mark.timeout(240)
def test_the_nodes_run_on_the_base_dependencies(tmp_path):
    bundle = make_bundle(tmp_path / "bundle", history=True)
    script = CHILD.format(blocked=EXTRAS_ONLY, bundle=str(bundle))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=200)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["seconds"] > 0
    project = tomllib.loads((ROOT / "training" / "pyproject.toml").read_text())["project"]
    assert set(project["dependencies"]) == set(IMPORT_NAMES)
    # Every third-party top-level module the nodes imported is a base dependency, one of theirs, or the
    # ROS side (rclpy and the message packages: apt on a stock Jazzy, the ros-jazzy-* wheels here).
    stdlib = set(sys.stdlib_module_names)
    ours = {"bag_dynamics_training", "bag_dynamics_predictor"}
    theirs = {
        "torchgen",
        "typing_extensions",
        "cython_runtime",  # torch's, numpy's
        "cuda",  # cuda-python, which PyPI's (CUDA) build of torch imports: what a Python 3.12 venv gets here
        "lz4",
        "ruamel",
        "backports",
        "apsw",
        "zstandard",
    }  # rosbags' (compression, YAML, SQLite)
    ros = {"rclpy", "ament_index_python", "rosidl_parser", "rpyutils"}
    third_party = {m for m in result["modules"] if not m.startswith("_")} - stdlib - ours
    unexplained = {m for m in third_party - set(IMPORT_NAMES.values()) - theirs - ros
                   if not m.endswith(("_msgs", "_interfaces"))}  # fmt: skip
    assert not unexplained, f"imported, but neither a base dependency nor ROS: {sorted(unexplained)}"
    assert not set(EXTRAS_ONLY) & set(result["modules"])


def test_package_xml_names_a_rosdep_key_for_every_base_dependency():
    """`rosdep install --from-paths src` on a stock Jazzy must bring every module the nodes import."""
    root = ElementTree.parse(PACKAGE_XML).getroot()
    exec_depends = {element.text for element in root.iter("exec_depend")}
    project = tomllib.loads((ROOT / "training" / "pyproject.toml").read_text())["project"]
    assert set(ROSDEP_KEYS) == set(project["dependencies"])
    missing = {name: key for name, key in ROSDEP_KEYS.items() if key not in exec_depends}
    assert not missing, f"{PACKAGE_XML.name} names no exec_depend for {missing}"

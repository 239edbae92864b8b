"""The workspace: the setup step is idempotent, the wheels' CMake exports are
fixed inside the venv, and ros_ws builds from a clean copy of its sources."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support import ROOT

VENV = Path(sys.prefix)


def test_second_setup_run_has_nothing_to_do():
    result = subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True, check=True)
    assert result.stdout.splitlines() == [
        "[setup] virtual environment up to date",
        "[setup] ros_ws/install up to date",
    ]


def test_wheel_cmake_exports_name_existing_include_dirs():
    exports = sorted((VENV / "share").glob("*/cmake/*__rosidl_generator_pyExport.cmake"))
    assert exports, "no rosidl_generator_py exports found in the venv"
    import re
    import sysconfig

    for path in exports:
        text = path.read_text()
        assert "/opt/python/cp3" not in text, path  # the wheels' build machine (cp311, cp312)
        found = re.findall(r'INTERFACE_INCLUDE_DIRECTORIES "([^"]*)"', text)
        assert found, f"{path}: no INTERFACE_INCLUDE_DIRECTORIES"
        for directory in (d for entry in found for d in entry.split(";") if d):
            assert Path(directory).is_dir(), f"{path} names {directory}, which does not exist"
            assert (Path(directory) / "Python.h").is_file() or "numpy" in directory, directory
    assert sysconfig.get_paths()["include"] in exports[0].read_text()


def _clean_install(tmp_path: Path, env: dict[str, str]) -> Path:
    """The install of a build from clean sources: setup.sh's own when it built the current sources from
    nothing (a fresh clone, as in CI: building them again would prove nothing more), else one made here."""
    install = ROOT / "ros_ws" / "install"
    marker, stamp = install / ".clean-build", install / ".setup-stamp"
    if marker.is_file() and stamp.is_file() and marker.read_text() == stamp.read_text():
        return install
    src = tmp_path / "src"
    shutil.copytree(ROOT / "ros_ws" / "src", src, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run(["colcon", "--log-base", "log", "build", "--base-paths", "src", "--event-handlers",
                    "console_direct-"], cwd=tmp_path, env=env, check=True, capture_output=True)  # fmt: skip
    return tmp_path / "install"


@pytest.mark.slow
def test_workspace_builds_from_clean_sources(tmp_path):
    env = {
        **os.environ,
        "AMENT_PREFIX_PATH": str(VENV),
        "CMAKE_PREFIX_PATH": str(VENV),
        "PATH": f"{VENV / 'bin'}:{os.environ['PATH']}",
    }
    env.pop("PYTHONPATH", None)
    install = _clean_install(tmp_path, env)
    site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
    assert (install / "bag_dynamics_msgs" / site / "bag_dynamics_msgs" / "msg" / "_action.py").is_file()
    assert (install / "bag_dynamics_predictor" / site / "bag_dynamics_predictor" / "point_cloud.py").is_file()
    assert (install / "bag_dynamics_msgs" / "share" / "bag_dynamics_msgs" / "srv" / "PredictRollout.srv").is_file()

    # The install alone provides the types (PYTHONPATH cleared, only its local_setup sourced).
    check = (
        "import bag_dynamics_msgs.msg as m, bag_dynamics_msgs.srv as s, bag_dynamics_predictor.point_cloud\n"
        f"assert m.__file__.startswith({str(install)!r}), m.__file__\n"
        "m.Action(); m.Rollout(); m.Episode(); s.PredictRollout.Request(); s.PredictRollouts.Response()\n"
    )
    subprocess.run(
        ["bash", "-c", f'source "{install}/local_setup.bash" && exec python -c "$0"', check],
        env=env,
        check=True,
    )

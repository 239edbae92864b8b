"""Every module of bag_dynamics_training imports without loading ROS."""

import os
import pkgutil
import subprocess
import sys

import bag_dynamics_training

CHECK = """
import importlib, pkgutil, sys
import bag_dynamics_training
names = [m.name for m in pkgutil.walk_packages(bag_dynamics_training.__path__, "bag_dynamics_training.")]
for name in names:
    importlib.import_module(name)
ros = sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py", "sensor_msgs", "std_msgs"))
assert not ros, ros
print(len(names))
"""


def test_training_imports_without_ros():
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "LD_LIBRARY_PATH")}
    result = subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    modules = list(pkgutil.walk_packages(bag_dynamics_training.__path__, "bag_dynamics_training."))
    assert int(result.stdout) == len(modules) > 10

# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
import glob
import os

from setuptools import find_packages, setup

PACKAGE = "bag_dynamics_predictor"
# The committed model bundles live in the package (bundles/task<N>/), so an
# out-of-tree build installs them too; bundles/task1 is the node's default.
BUNDLES = sorted(d for d in glob.glob("bundles/task*") if os.path.isdir(d))
if "bundles/task1" not in BUNDLES:
    raise SystemExit("bag_dynamics_predictor: bundles/task1 (the default model bundle) is missing")
bundle_files = [(f"share/{PACKAGE}/{d}", sorted(f for f in glob.glob(f"{d}/*") if os.path.isfile(f))) for d in BUNDLES]

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", ["config/predictor.yaml"]),
        (f"share/{PACKAGE}/launch", ["launch/predictor.launch.py", "launch/closed_loop.launch.py"]),
        (f"share/{PACKAGE}", ["LICENSE"]),
        (f"share/{PACKAGE}/viz", ["viz/predictor.rviz", "viz/foxglove_layout.json"]),
        *bundle_files,
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="bag_dynamics maintainers",
    maintainer_email="bag-dynamics@example.org",
    description="Graph-network prediction of a deformable bag and rigid spheres under planned actions.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"predictor_node = {PACKAGE}.predictor_node:main",
            f"replay = {PACKAGE}.replay:main",
            f"example_client = {PACKAGE}.example_client:main",
            f"bag_world = {PACKAGE}.bag_world:main",
            f"planner_node = {PACKAGE}.planner_node:main",
        ]
    },
)

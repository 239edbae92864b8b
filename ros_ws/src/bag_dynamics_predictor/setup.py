import glob
import os

from setuptools import find_packages, setup

PACKAGE = "bag_dynamics_predictor"
HERE = os.path.dirname(os.path.abspath(__file__))
# The committed model bundle (repository root models/), installed as the default.
BUNDLE = os.path.relpath(os.path.join(HERE, "..", "..", "..", "models", "task1", "bundle"), HERE)
bundle_files = sorted(f for f in glob.glob(os.path.join(BUNDLE, "*")) if os.path.isfile(f))

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", ["config/predictor.yaml"]),
        (f"share/{PACKAGE}/launch", ["launch/predictor.launch.py"]),
        *([(f"share/{PACKAGE}/bundles/task1", bundle_files)] if bundle_files else []),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="bag_dynamics maintainers",
    maintainer_email="bag-dynamics@example.org",
    description="Graph-network prediction of a deformable bag and rigid spheres under planned actions.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"predictor_node = {PACKAGE}.predictor_node:main", f"replay = {PACKAGE}.replay:main"]
    },
)

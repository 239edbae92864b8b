from setuptools import find_packages, setup

PACKAGE = "bag_dynamics_predictor"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="bag_dynamics maintainers",
    maintainer_email="bag-dynamics@example.org",
    description="Graph-network prediction of a deformable bag and rigid spheres under planned actions.",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)

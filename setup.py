"""ament_python package orbiter_ros: scroll-compressor orbiter axial dynamics for ROS 2."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "orbiter_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/bags", glob("bags/*.json")),
    ],
    include_package_data=True,
    install_requires=["setuptools", "numpy", "scipy", "numba", "pyyaml", "rosbags", "rerun-sdk",
                      "shapely", "CoolProp", "matplotlib", "tqdm"],
    zip_safe=False,
    maintainer="orbiter_ros developers",
    maintainer_email="orbiter-ros@example.invalid",
    description="Replays scroll-compressor rig data through a constrained model of the "
    "orbiting scroll's axial motion (z_o, theta_x, theta_y).",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "orbiter = orbiter_ros.cli:main",
            "pressure_ingest = orbiter_ros.nodes.pressure_ingest:main",
            "dynamics = orbiter_ros.nodes.dynamics:main",
            "monitor = orbiter_ros.nodes.monitor:main",
            "bag_replay = orbiter_ros.nodes.bag_replay:main",
        ],
    },
)

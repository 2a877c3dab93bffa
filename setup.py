"""ament_python package orbiter_ros: scroll-compressor orbiter axial dynamics for ROS 2."""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "orbiter_ros"


def bag_files() -> list[tuple[str, list[str]]]:
    """The bundled bags (directories with metadata.yaml) and their sidecars, for share/orbiter_ros/bags."""
    out = [(f"share/{PACKAGE}/bags", sorted(glob("bags/*.json")))]
    for meta in sorted(Path("bags").glob("*/metadata.yaml")):
        d = meta.parent
        out.append((f"share/{PACKAGE}/bags/{d.name}", sorted(str(f) for f in d.iterdir() if f.is_file())))
    return out


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        *bag_files(),
    ],
    include_package_data=True,
    install_requires=["setuptools", "numpy", "scipy", "numba", "pyyaml", "rosbags", "mcap", "rerun-sdk", "pyarrow",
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
            "orbiter_nodes = orbiter_ros.nodes.composed:main",
        ],
    },
)

"""ament_python package; `pip install .` works without ROS and gives the `heli-lmi` command."""

from glob import glob

from setuptools import find_packages, setup

package_name = "heli_lmi_ros"
nodes = ["synthesis_node", "controller_node", "plant_sim_node", "reference_node", "recorder_node"]

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    python_requires=">=3.11",
    install_requires=[
        "setuptools",
        "numpy>=1.26",
        "scipy>=1.11",
        "cvxpy>=1.5",
        "clarabel>=0.9",
        "scs>=3.2",
        "mcap>=1.2",
        # recording.py uses rosbags internals (Writer.storage .chunk/.close_chunk/.bio for the durable flush,
        # rosbag2.metadata.parse_qos in recover): tested on 0.11, checked by test_recording.
        "rosbags>=0.11,<0.12",
        "matplotlib>=3.8",
        "pyyaml>=6.0",
    ],
    # pytest < 8: Jazzy's launch_testing pytest plugin does not load under pytest 8+.
    # distributed: `heli-lmi campaign --scheduler` (dask.distributed); test includes it so the cluster test runs in CI.
    # flake8 and its plugins: the standard Jazzy set, so test_linters runs the ament_flake8 check in CI too.
    extras_require={
        "test": [
            "pytest>=7.4,<8",
            # the README's test command runs one worker a core (-n auto)
            "pytest-xdist>=3.5",
            "hypothesis>=6.100",
            "mcap-ros2-support>=0.5",
            "ruff>=0.6",
            "dask[distributed]>=2024.1",
            # python-control's disk_margins (with slycot) referees margins.disk_margin in test_margins.py
            "control>=0.10.2",
            "slycot>=0.6",
            "flake8>=6.1",
            "flake8-builtins",
            "flake8-comprehensions",
            "flake8-docstrings",
            "flake8-import-order",
            "flake8-quotes",
            "flake8-blind-except",
            "flake8-class-newline",
            "flake8-deprecated",
        ],
        "distributed": ["dask[distributed]>=2024.1"],
        # the manual in doc/ (sphinx-build -W -b html doc doc/_build/html)
        "doc": ["sphinx>=7.2", "myst-parser>=2.0", "numpydoc>=1.6"],
    },
    zip_safe=True,
    maintainer="heli_lmi_ros developers",
    maintainer_email="heli-lmi-ros@users.noreply.github.com",
    description="LMI H-infinity tracking control of a small-scale helicopter for ROS 2 Jazzy",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["heli-lmi = heli_lmi_ros.cli:main"] + [f"{n} = heli_lmi_ros.nodes.{n}:main" for n in nodes],
    },
)

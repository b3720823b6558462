"""ament_python package cbha_kinematics: console scripts land in lib/cbha_kinematics/ for `ros2 run`."""

from glob import glob

from setuptools import Extension, find_packages, setup

PACKAGE = "cbha_kinematics"

# Executables `ros2 run cbha_kinematics <exe>` finds, and the `cbha` command.
CONSOLE_SCRIPTS = [
    "cbha = cbha_kinematics.cli.main:main",
    "fk_node = cbha_kinematics.nodes.fk_node:main",
    "ik_node = cbha_kinematics.nodes.ik_node:main",
    "trajectory_node = cbha_kinematics.nodes.trajectory_node:main",
    "driver_node = cbha_kinematics.nodes.driver_node:main",
    "recorder_node = cbha_kinematics.nodes.recorder_node:main",
    "suite_node = cbha_kinematics.nodes.suite_node:main",
    "bag_player = cbha_kinematics.nodes.bag_player:main",
]

# The compiled float kernels of the kinematics and the IK step (cbha_kinematics/_kernel.c, plain C on the
# CPython C API): a C compiler and the Python headers build it (`colcon build`, `bash scripts/setup.sh`).
# No fused multiply-add: the kernels compute what their Python-float predecessors did, to the last bit.
KERNEL = Extension(
    f"{PACKAGE}._kernel",
    sources=[f"{PACKAGE}/_kernel.c"],
    extra_compile_args=["-O2", "-ffp-contract=off"],
)

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    # py.typed (PEP 561: the package ships its type hints); the parameter schema (cbha_kinematics/schema)
    package_data={PACKAGE: ["py.typed", "schema/*.yaml", "_kernel.pyi"]},
    ext_modules=[KERNEL],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml") + glob("config/*.rviz")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,  # an extension module
    maintainer="cbha developers",
    maintainer_email="dev@cbha-robotics.org",
    description="ROS 2 node suite for the Robotino-XT CBHA continuum manipulator.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)

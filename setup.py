"""ament_python package: console scripts go to lib/<pkg> (setup.cfg), data under share/<pkg>."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "kinova_torque_ctrl"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")
         + glob("config/*.rviz") + glob("config/*.json")),
        (f"share/{PACKAGE}/config/studies", glob("config/studies/*.yaml")),
        (f"share/{PACKAGE}/urdf", glob("urdf/*.urdf")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="kinova_torque_ctrl developers",
    maintainer_email="dev@kinova-torque-ctrl.invalid",
    description="Torque control of a Kinova Gen3: task QP + ID / PF / ET inner loops.",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            f"ktc = {PACKAGE}.cli:main",
            f"sim_bridge = {PACKAGE}.nodes.sim_bridge:main",
            f"task_qp = {PACKAGE}.nodes.task_qp:main",
            f"inner_loop = {PACKAGE}.nodes.inner_loop:main",
            f"recorder = {PACKAGE}.nodes.recorder:main",
            f"kortex_bridge = {PACKAGE}.nodes.kortex_bridge:main",
        ],
    },
)

"""ament_python package driving_intention (also installable with pip)."""
import glob
import os

from setuptools import Extension, find_packages, setup

PACKAGE = "driving_intention"
HEADERS = ["driving_intention/_buffers.h"]     # shared by the core's C kernels


def tree(src, dst_root):
    """data_files entries for every file under src, kept in its sub-folders below dst_root."""
    entries = {}
    for path in glob.glob(os.path.join(src, "**", "*"), recursive=True):
        if os.path.isfile(path):
            rel_dir = os.path.relpath(os.path.dirname(path), ".")
            entries.setdefault(os.path.join(dst_root, rel_dir), []).append(path)
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.3.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob.glob("launch/*.py")),
    ]
    + tree("config", f"share/{PACKAGE}"),
    package_data={PACKAGE: ["data/*"]},
    # the node's wire-format loops compiled (ros/_wire.c); optional: without a C compiler the package
    # installs and ros/cdr.py, ros/cdr_answer.py run the same loops in Python
    ext_modules=[Extension(f"{PACKAGE}.ros._wire", ["driving_intention/ros/_wire.c"], optional=True,
                           extra_compile_args=["-O2", "-Wall", "-Wno-jump-misses-init"]),
                 Extension(f"{PACKAGE}.models._hmm", ["driving_intention/models/_hmm.c"], optional=True, depends=HEADERS,
                           extra_compile_args=["-O2", "-Wall", "-Wno-jump-misses-init"]),
                 Extension(f"{PACKAGE}._resample", ["driving_intention/_resample.c"], optional=True, depends=HEADERS,
                           extra_compile_args=["-O2", "-Wall", "-Wno-jump-misses-init", "-ffp-contract=off"]),
                 Extension(f"{PACKAGE}._lanes", ["driving_intention/_lanes.c"], optional=True, depends=HEADERS,
                           extra_compile_args=["-O2", "-Wall", "-Wno-jump-misses-init", "-ffp-contract=off"]),
                 Extension(f"{PACKAGE}._paths", ["driving_intention/_paths.c"], optional=True, depends=HEADERS,
                           extra_compile_args=["-O2", "-Wall", "-Wno-jump-misses-init", "-ffp-contract=off"]),
                 Extension(f"{PACKAGE}.estimation._noise", ["driving_intention/estimation/_noise.c"], optional=True,
                           depends=HEADERS, extra_compile_args=["-O2", "-Wall", "-Wno-jump-misses-init"])],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="driving_intention developers",
    maintainer_email="driving-intention@example.com",
    description="Lane-change intention prediction with per-intention HMMs (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "predictor = driving_intention.ros.node:main",
            "predictor_lifecycle = driving_intention.ros.lifecycle:main",
            "sumo_feed = driving_intention.ros.sumo_feed:main",
            "driving-intention = driving_intention.cli:main",
        ],
    },
)

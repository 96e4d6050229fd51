"""ament_python package of roadsense: builds with colcon, or with pip into a venv (setup.sh)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "perception_nodes"
NODES = [
    "camera_node",
    "sgdepth_node",
    "lane_node",
    "detection_node",
    "distance_node",
    "gui_node",
    "bag_player",
    "recorder",
    "foxglove_node",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={PACKAGE: ["weights/*.pt", "weights/*.md", "weights/*.json", "hud/assets/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/graphs", glob("config/graphs/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    # the Python dependencies the package imports (pinned in requirements/pins.txt; the ROS ones are in
    # package.xml); test/test_package_metadata.py checks both lists against the imports
    install_requires=["setuptools", "numpy", "opencv-python-headless", "PyYAML", "torch", "rosbags", "mcap",
                      "foxglove-sdk", "onnxruntime"],
    # `perception batch --engine ray`: optional, pinned in requirements/ray.txt (.ci/run installs it)
    extras_require={"ray": ["ray"], "openvino": ["openvino"]},
    zip_safe=False,
    maintainer="roadsense maintainers",
    maintainer_email="maintainers@roadsense.dev",
    description="Camera-only driver-assistance perception as a ROS 2 node graph",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"perception = {PACKAGE}.cli:main"]
        + [f"{name} = {PACKAGE}.nodes.{name}:main" for name in NODES],
    },
)

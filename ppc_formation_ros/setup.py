from setuptools import find_packages, setup

package_name = "ppc_formation_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ppc-formation developers",
    maintainer_email="ppc-formation@users.noreply.github.com",
    description="Prescribed performance distance-based formation control (Mehdifar et al.): "
                "pure core, offline simulator and ROS 2 nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # the nodes (`ros2 run ppc_formation_ros <name>`); the launcher starts these when installed
            "agent = ppc_formation_ros.nodes.agent:main",
            "world = ppc_formation_ros.nodes.world:main",
            "leader = ppc_formation_ros.nodes.leader:main",
            "recorder = ppc_formation_ros.nodes.recorder:main",
            "player = ppc_formation_ros.nodes.player:entry_point",
            "markers = ppc_formation_ros.nodes.markers:main",
            "foxglove_bridge = ppc_formation_ros.nodes.foxglove_bridge:main",
            "container = ppc_formation_ros.nodes.container:main",
            # the run's fork server, which the launcher forks the node processes from
            "forkserver = ppc_formation_ros.nodes.forkserver:main",
            # the launcher and the keyboard teleop
            "run_formation = ppc_formation_ros.cli.run_formation:entry_point",
            "teleop = ppc_formation_ros.tools.teleop_keyboard:entry_point",
        ],
    },
)

from setuptools import find_packages, setup

package_name = "ppc_formation_msgs_py"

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
    description="ppc-formation's message conventions: topic names, QoS profiles, frame names and "
                "numpy<->message converters over standard common_interfaces types.",
    license="Apache-2.0",
)

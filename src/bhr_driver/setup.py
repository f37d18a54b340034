from glob import glob

from setuptools import find_packages, setup

package_name = "bhr_driver"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # The robot description and node parameters live in the workspace's config/ folder;
        # installing them here lets `ros2 run` find them through the ament index.
        ("share/" + package_name + "/config", sorted(glob("../../config/*.yaml"))),
        ("share/" + package_name + "/config/worlds", sorted(glob("../../config/worlds/*.yaml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="BHR developers",
    maintainer_email="bhr@example.org",
    description="Dynamixel Protocol 1.0 driver, simulated AX-12A chain and robot model for the Bioloid humanoid.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dynamixel_driver = bhr_driver.driver_node:main",
            "ax12_sim = bhr_driver.sim.ax12_sim_node:main",
        ],
    },
)

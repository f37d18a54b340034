from setuptools import find_packages, setup

package_name = "bhr_imitation"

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
    maintainer="BHR developers",
    maintainer_email="bhr@example.org",
    description="BVH motion capture parsing and forward kinematics, retargeting, the imitator node and DTW scoring.",
    license="Apache-2.0",
    entry_points={
        # Executables are added here as the package's nodes land (see DESIGN.md section 3).
        "console_scripts": [
            "imitator = bhr_imitation.imitator_node:main",
        ],
    },
)

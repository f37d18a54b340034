from setuptools import find_packages, setup

package_name = "bhr_learning"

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
    description="Babbling and exploration nodes, the experience recorder, datasets from bags and the learners.",
    license="Apache-2.0",
    entry_points={
        # Executables are added here as the package's nodes land (see DESIGN.md section 3).
        "console_scripts": [
            "recorder = bhr_learning.bags.recorder_node:main",
            "babbler = bhr_learning.stage1.babbler_node:main",
            "learner = bhr_learning.learner_node:main",
            "explorer = bhr_learning.stage2.explorer_node:main",
        ],
    },
)

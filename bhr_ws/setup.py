"""The workspace tooling package: the user-facing ``bhr`` command and the node-graph test harness."""

from setuptools import find_packages, setup

setup(
    name="bhr_ws",
    version="0.1.0",
    packages=find_packages(include=["bhr_ws", "bhr_ws.*"]),
    python_requires=">=3.11",
    # The bhr packages it imports (installed from src/ with --no-deps, as `make setup` does), and the rest.
    install_requires=["bhr_driver", "bhr_perception", "bhr_learning", "bhr_imitation", "numpy", "PyYAML"],
    description="BHR workspace tooling: the bhr command, node-graph management and test fixtures.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["bhr = bhr_ws.cli:main"]},
)

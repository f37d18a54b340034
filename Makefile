# BHR workspace. `make demo` and `make test` set everything up first (idempotent, fast when done).

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.bhr-setup-stamp
PACKAGES := src/bhr_driver src/bhr_perception src/bhr_learning src/bhr_imitation bhr_ws
SETUP_INPUTS := bhr_ws/requirements.txt bhr_ws/constraints.txt $(foreach p,$(PACKAGES),$(p)/setup.py) \
	$(wildcard src/*/package.xml src/*/setup.cfg)
PYTEST_ARGS ?=
# Data and test tools kept next to the repository, not in it (the tests find ../shared/data the same way).
SHARED ?= $(abspath $(CURDIR)/../shared)
VENDOR ?= $(SHARED)/vendor
VENDOR_BUILD := bhr_ws/build/vendor
ROS2CLI_STAMP := $(VENV)/.bhr-ros2cli-stamp
ROS2CLI_ARCHIVES := $(VENDOR)/ros2cli-jazzy.tar.gz $(VENDOR)/rosidl_runtime_py-jazzy.tar.gz
ROS2CLI_PACKAGES := ros2cli ros2pkg ros2run ros2node ros2topic ros2service ros2param ros2interface

.PHONY: setup test lint demo bench colcon ros2cli clean

setup: $(STAMP)

$(STAMP): $(SETUP_INPUTS)
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else "BHR needs Python 3.11 (the ROS 2 Jazzy wheels are built for it); found " + sys.version.split()[0])'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r bhr_ws/requirements.txt -c bhr_ws/constraints.txt
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
		$(foreach p,$(PACKAGES),-e $(p))
	@touch $(STAMP)
	@echo "BHR environment ready in $(VENV)"

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# Every test but the slow ones (a whole stage's node graph faster than real time, or a demo) runs in two processes,
# file by file (a module's fixtures stay in one process), each with one math-library thread so that the two do not
# fight over the cores; the slow tests then run one at a time, since their graphs need both cores to keep up with
# the simulated clock. Both passes run even when the first fails. PYTEST_ARGS runs one plain pytest instead.
ONE_THREAD := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1
test: lint ros2cli
ifeq ($(strip $(PYTEST_ARGS)),)
	@status=0; \
	$(ONE_THREAD) $(BIN)/python -m pytest -m "not slow" -n 2 --dist loadfile || status=$$?; \
	$(BIN)/python -m pytest -m slow || status=$$?; \
	exit $$status
else
	$(BIN)/python -m pytest $(PYTEST_ARGS)
endif

demo: setup
	$(BIN)/bhr demo

bench: setup
	$(BIN)/python benchmarks/driver_loop.py

# Build the packages into the `ros2 run` layout (bhr_ws/install/<pkg>/lib/<pkg>/<exe>).
colcon: setup
	COLCON_LOG_PATH=bhr_ws/log $(BIN)/colcon build --base-paths src \
		--build-base bhr_ws/build --install-base bhr_ws/install

# The ROS 2 Jazzy command line (`ros2 run/node/topic/param/service/interface`) for the tests that drive the
# packages as a ROS user does. A test tool on no package registry: installed from the sources in $(VENDOR)
# when that folder is there (tests/test_ros2cli.py skips without it).
ifneq ($(wildcard $(ROS2CLI_ARCHIVES)),)
ros2cli: $(ROS2CLI_STAMP)
else
ros2cli:
	@echo "ros2cli: no vendored ROS 2 command line in $(VENDOR) (set VENDOR=DIR); the ros2 CLI tests will skip"
endif

$(ROS2CLI_STAMP): $(ROS2CLI_ARCHIVES) bhr_ws/requirements-ros2cli.txt | $(STAMP)
	rm -rf $(VENDOR_BUILD)
	mkdir -p $(VENDOR_BUILD)
	$(foreach a,$(ROS2CLI_ARCHIVES),tar -xzf $(a) -C $(VENDOR_BUILD) &&) true
	$(BIN)/python -m pip install --quiet --disable-pip-version-check \
		-r bhr_ws/requirements-ros2cli.txt -c bhr_ws/constraints.txt
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
		./$(VENDOR_BUILD)/rosidl_runtime_py $(foreach p,$(ROS2CLI_PACKAGES),./$(VENDOR_BUILD)/ros2cli/$(p))
	@touch $(ROS2CLI_STAMP)
	@echo "ros2 command line ready: $(BIN)/ros2"

clean:
	rm -rf bhr_ws/build bhr_ws/install bhr_ws/log .pytest_cache

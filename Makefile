# BHR workspace. `make demo` and `make test` set everything up first (idempotent, fast when done).

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.bhr-setup-stamp
PACKAGES := src/bhr_driver src/bhr_perception src/bhr_learning src/bhr_imitation bhr_ws
SETUP_INPUTS := bhr_ws/requirements.txt bhr_ws/constraints.txt $(foreach p,$(PACKAGES),$(p)/setup.py) \
	$(wildcard src/*/package.xml src/*/setup.cfg)
PYTEST_ARGS ?=

.PHONY: setup test lint demo bench colcon clean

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

test: lint
	$(BIN)/python -m pytest $(PYTEST_ARGS)

demo: setup
	$(BIN)/bhr demo

bench: setup
	$(BIN)/python benchmarks/driver_loop.py

# Build the packages into the `ros2 run` layout (bhr_ws/install/<pkg>/lib/<pkg>/<exe>).
colcon: setup
	COLCON_LOG_PATH=bhr_ws/log $(BIN)/colcon build --base-paths src \
		--build-base bhr_ws/build --install-base bhr_ws/install

clean:
	rm -rf bhr_ws/build bhr_ws/install bhr_ws/log .pytest_cache

# Corral: build, test and benchmark entry points.
# Builds share one optimised profile and a target dir outside the clone, so repeated runs
# (and CI on the same machine) reuse the compiled dependency tree.

export CARGO_TARGET_DIR ?= $(HOME)/.cache/corral/target
CARGO ?= cargo
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SCENARIO ?= scenarios/paper-sim.toml

.PHONY: all build install demo test test-rust test-python bench bench-python bench-criterion clean-target help

all: build

help:
	@echo "make demo             install, then train 2 catchers for a few minutes on CPU -> runs/demo/"
	@echo "make build            build the simulator and corral-server (release profile)"
	@echo "make install          build the wheel and install it (+ test extras) into $(VENV)"
	@echo "make test             run the whole test suite (Rust, then Python in $(VENV))"
	@echo "make bench-python     corral bench: the Python loop vs the Rust loop in one process"
	@echo "make bench            corral-server bench on SCENARIO=$(SCENARIO), 1 and 2 threads"
	@echo "make bench-criterion  criterion benches of the simulator and the sensors"

build:
	$(CARGO) build --release --locked

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# `pip install .` builds the wheel with maturin (same profile and target dir as the tests);
# the extras bring the test tools, the PyTorch learner stack and the zenoh client.
install: $(PY)
	$(PY) -m pip install --quiet ".[test,learn]"

demo: install
	$(VENV)/bin/corral train configs/demo.toml --output runs/demo
	@echo "wrote runs/demo/summary.json, runs/demo/learning_curve.png, runs/demo/trajectories.png"

# NOTE: `cargo test` also builds target/release/corral-server, which the Python tests of the
# zenoh server start; `test` reuses it rather than building it again with other features.
test: test-rust install
	$(PY) -m pytest tests/python

test-rust:
	$(CARGO) test --release --locked

test-python: install build
	$(PY) -m pytest tests/python

bench: build
	$(CARGO_TARGET_DIR)/release/corral-server bench --scenario $(SCENARIO) --envs 64 --threads 1 --json
	$(CARGO_TARGET_DIR)/release/corral-server bench --scenario $(SCENARIO) --envs 64 --threads 2 --json

bench-python: install
	$(VENV)/bin/corral bench --scenario $(SCENARIO) --envs 64 --threads 1
	$(VENV)/bin/corral bench --scenario $(SCENARIO) --envs 64 --threads 2

bench-criterion:
	$(CARGO) bench --locked -p corral-sim -p corral-sensors

clean-target:
	rm -rf $(CARGO_TARGET_DIR)

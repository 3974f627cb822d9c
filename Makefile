# Corral: build, test and benchmark entry points.
# Builds share one optimised profile and a target dir outside the clone, so repeated runs
# (and CI on the same machine) reuse the compiled dependency tree.

export CARGO_TARGET_DIR ?= $(HOME)/.cache/corral/target
CARGO ?= cargo
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SCENARIO ?= scenarios/paper-sim.toml
# Every package `make install` puts into $(VENV), build backend (maturin) and pip included,
# is pinned here; `make lock` refreshes it. PIP_CONSTRAINT (not `-c`) also reaches the
# isolated environment in which pip builds the wheel.
CONSTRAINTS := $(CURDIR)/constraints.txt
PIN := PIP_CONSTRAINT=$(CONSTRAINTS)
# The extras the lock covers: everything the suite, the learner and the remote client use.
EXTRAS := test,learn,remote,pettingzoo,baselines,export,replay
LATEST_VENV ?= .venv-latest

.PHONY: all build test-build install demo test test-rust test-python test-latest lock bench bench-python bench-criterion clean-target help

all: build

help:
	@echo "make demo             install, then train 2 catchers for a few minutes on CPU -> runs/demo/"
	@echo "make build            build the simulator and corral-server (release profile)"
	@echo "make install          build the wheel and install it (+ test extras) into $(VENV)"
	@echo "make test             run the whole test suite (Rust, then Python in $(VENV))"
	@echo "make test-latest      the Python suite on the newest allowed releases (unpinned, in $(LATEST_VENV))"
	@echo "make lock             test-latest, then pin what it installed into constraints.txt"
	@echo "make bench-python     corral bench: the Python loop vs the Rust loop in one process"
	@echo "make bench            corral-server bench on SCENARIO=$(SCENARIO), 1 and 2 threads"
	@echo "make bench-criterion  criterion benches of the simulator and the sensors"

build:
	$(CARGO) build --release --locked

# NOTE: the corral-server binary the Python tests start, built the way `cargo test` builds it:
# a plain `cargo build` resolves the dependencies' features without the dev-dependencies and
# so compiles much of the tree (zenoh included) a second time.
test-build:
	$(CARGO) test --release --locked --no-run

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIN) $(PY) -m pip install --quiet --upgrade pip

# `pip install .` builds the wheel with maturin (same profile and target dir as the tests);
# the extras bring the test tools, the PyTorch learner stack and the zenoh client, all at
# the versions of constraints.txt.
install: $(PY)
	$(PIN) $(PY) -m pip install --quiet ".[$(EXTRAS)]"

demo: install
	$(VENV)/bin/corral train configs/demo.toml --output runs/demo
	@echo "wrote runs/demo/summary.json, runs/demo/learning_curve.png, runs/demo/trajectories.png"

# NOTE: `cargo test` also builds target/release/corral-server, which the Python tests of the
# zenoh server start; `test` reuses it rather than building it again with other features.
test: test-rust install
	$(PY) -m pytest tests/python

test-rust:
	$(CARGO) test --release --locked

test-python: install test-build
	$(PY) -m pytest tests/python

# NOTE: no constraints here on purpose: the newest releases the package's ranges allow, so an
# upstream release that breaks Corral fails here first, not in CI.
test-latest: test-build
	rm -rf $(LATEST_VENV)
	$(PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager maturin ".[$(EXTRAS)]"
	$(LATEST_VENV)/bin/python -m pytest tests/python

lock: test-latest
	{ echo "# Pins for make install / make test: every package of .[$(EXTRAS)], pip and maturin."; \
	  echo "# Written by make lock from the newest releases that passed make test-latest"; \
	  echo "# ($$($(LATEST_VENV)/bin/python -c 'import platform; print(platform.python_implementation(), platform.python_version(), platform.machine())'), $$(date -u +%F))."; \
	  $(LATEST_VENV)/bin/python -m pip freeze --all --exclude corral; } > constraints.txt
	@echo "wrote constraints.txt"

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

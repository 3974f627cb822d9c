# Corral: build, test and benchmark entry points.
# Builds go to a target dir outside the clone, so repeated runs (and CI on the same machine)
# reuse the compiled dependency tree; tests and the wheel share the fast profile, what users
# run from cargo and the benchmarks the release profile (Cargo.toml).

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

# Cargo profile of the Rust tests, of the corral-server the Python tests start and of the
# wheel (Cargo.toml's [profile.fast]: built for compile time); `make build` and the
# benchmarks use `release`.
FAST := fast
SERVER := $(CARGO_TARGET_DIR)/$(FAST)/corral-server
# The wheel `make install` builds (maturin, [tool.maturin] profile) before installing it.
WHEELS := dist
# What the demo needs; `make install` / `make test` install every extra of EXTRAS.
DEMO_EXTRAS := learn
WITH ?= $(EXTRAS)
# One line per phase with its elapsed time (scripts/phase).
PHASE := scripts/phase
# The Python suite on every core (pytest-xdist), each worker's torch on one thread (two
# workers' OpenMP pools spinning on two cores slow both); it starts the test build's server.
PYTEST_WORKERS ?= auto
PYTEST_ENV := env CORRAL_SERVER=$(SERVER) OMP_NUM_THREADS=1
PYTEST_ARGS := tests/python -n $(PYTEST_WORKERS)

.PHONY: all build test-build wheel py-deps install install-demo demo test test-rust test-python test-latest lock bench bench-python bench-criterion clean-target help _install _rust-for-test _python-suite _probe

all: build

help:
	@echo "make demo             install (learner extras), then train 2 catchers for about a minute on CPU -> runs/demo/"
	@echo "make build            build the simulator and corral-server (release profile)"
	@echo "make install          build the wheel and install it (+ every extra, pinned) into $(VENV)"
	@echo "make test             run the whole test suite (Rust, then Python in $(VENV))"
	@echo "make test-latest      the Python suite on the newest allowed releases (unpinned, in $(LATEST_VENV))"
	@echo "make lock             test-latest, then pin what it installed into constraints.txt"
	@echo "make bench-python     corral bench: the Python loop vs the Rust loop in one process"
	@echo "make bench            corral-server bench on SCENARIO=$(SCENARIO), 1 and 2 threads"
	@echo "make bench-criterion  criterion benches of the simulator and the sensors"

build:
	$(CARGO) build --release --locked

# The Rust test binaries and the corral-server the Python tests start, in the fast profile.
# NOTE: built the way `cargo test` builds it: a plain `cargo build` resolves the dependencies'
# features without the dev-dependencies and so compiles much of the tree (zenoh included) a
# second time.
test-build:
	@$(PHASE) "building the Rust tests and corral-server (cargo, profile $(FAST))" \
		$(CARGO) test --profile $(FAST) --locked --no-run

$(PY):
	@$(PHASE) "creating $(VENV) (pinned pip and maturin)" sh -c \
		'$(PYTHON) -m venv $(VENV) && $(PIN) $(PY) -m pip install --quiet --upgrade pip maturin'

# The pinned packages of the extras in WITH, without building the wheel (network-bound, so
# the targets below run it beside the CPU-bound Rust build).
py-deps: $(PY)
	@scripts/requirements $(WITH) > $(VENV)/requirements.txt
	@$(PHASE) "installing the pinned Python packages ($(WITH); the first time brings PyTorch, large)" \
		sh -c '$(PIN) $(PY) -m pip install --quiet -r $(VENV)/requirements.txt'

# The extension (crates/pybind: the simulator and the recorder; no zenoh, no tract) as a
# wheel in $(WHEELS)/, built with maturin as `pip install .` builds it.
wheel: $(PY)
	@rm -rf $(WHEELS)
	@$(PHASE) "building the extension wheel (maturin, profile $(FAST))" \
		$(VENV)/bin/maturin build --locked --out $(WHEELS)

# `pip install .` in two halves that overlap: the pinned packages download while the wheel
# compiles; then the wheel alone (--no-deps: its requirements are in already).
install: $(PY)
	@$(MAKE) --no-print-directory -j2 py-deps wheel WITH=$(WITH)
	@$(MAKE) --no-print-directory _install

_install:
	@$(PHASE) "installing the wheel into $(VENV)" \
		$(PY) -m pip install --quiet --no-deps --force-reinstall $(WHEELS)/corral-*.whl

install-demo: $(PY)
	@$(MAKE) --no-print-directory install WITH=$(DEMO_EXTRAS)

demo: install-demo
	@$(PHASE) "training the demo (corral train configs/demo.toml)" \
		$(VENV)/bin/corral train configs/demo.toml --output runs/demo
	@echo "wrote runs/demo/summary.json, runs/demo/learning_curve.png, runs/demo/trajectories.png"

# The wheel, then the Rust tests (they share the fast profile's dependency tree), one after
# the other: both are CPU-bound.
_rust-for-test:
	@$(MAKE) --no-print-directory wheel
	@$(MAKE) --no-print-directory test-build

# The whole suite. The pinned packages install while the Rust side compiles; the Python tests
# start the corral-server of the test build ($(SERVER)).
test: $(PY)
	@$(MAKE) --no-print-directory -j2 py-deps _rust-for-test WITH=$(EXTRAS)
	@$(MAKE) --no-print-directory _install
	@$(MAKE) --no-print-directory _probe
	@$(MAKE) --no-print-directory test-rust
	@$(MAKE) --no-print-directory _python-suite

# One line on the machine's speed (the simulator alone, one thread, about a second), so the
# times of a log can be compared with another machine's or another day's: this VM's speed
# varies several-fold (docs/performance.md). Informational: it fails nothing.
_probe:
	@sim=$$($(SERVER) bench --scenario $(SCENARIO) --envs 64 --threads 1 --steps 300 2>/dev/null | tail -n 1); \
		echo "[corral] this machine: $$(nproc 2>/dev/null || echo '?') cores; simulator alone: $${sim:-not measured}"

test-rust:
	@$(PHASE) "running the Rust suite" $(CARGO) test --profile $(FAST) --locked

test-python: install test-build
	@$(MAKE) --no-print-directory _python-suite

_python-suite:
	@$(PHASE) "running the Python suite ($(PYTEST_WORKERS) workers)" $(PYTEST_ENV) $(PY) -m pytest $(PYTEST_ARGS)

# NOTE: no constraints here on purpose: the newest releases the package's ranges allow, so an
# upstream release that breaks Corral fails here first, not in CI.
test-latest: test-build
	rm -rf $(LATEST_VENV)
	$(PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager maturin ".[$(EXTRAS)]"
	$(PYTEST_ENV) $(LATEST_VENV)/bin/python -m pytest $(PYTEST_ARGS)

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

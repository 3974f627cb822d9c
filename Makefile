# Corral: build, test and benchmark entry points.
# Builds share one optimised profile and a target dir outside the clone, so repeated runs
# (and CI on the same machine) reuse the compiled dependency tree.

export CARGO_TARGET_DIR ?= $(HOME)/.cache/corral/target
CARGO ?= cargo
SCENARIO ?= scenarios/paper-sim.toml

.PHONY: all build test test-rust bench bench-criterion clean-target help

all: build

help:
	@echo "make build            build the simulator and corral-server (release profile)"
	@echo "make test             run the whole test suite"
	@echo "make bench            corral-server bench on SCENARIO=$(SCENARIO), 1 and 2 threads"
	@echo "make bench-criterion  criterion benches of the simulator and the sensors"

build:
	$(CARGO) build --release --locked

test: test-rust

test-rust:
	$(CARGO) test --release --locked

bench: build
	$(CARGO_TARGET_DIR)/release/corral-server bench --scenario $(SCENARIO) --envs 64 --threads 1 --json
	$(CARGO_TARGET_DIR)/release/corral-server bench --scenario $(SCENARIO) --envs 64 --threads 2 --json

bench-criterion:
	$(CARGO) bench --locked -p corral-sim -p corral-sensors

clean-target:
	rm -rf $(CARGO_TARGET_DIR)

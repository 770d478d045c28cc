# iob: the two commands a new user needs are `make run` and `make test`; each sets up first.
# Everything runs through cargo's release profile so that tests, benchmarks and runs share
# one build.

SHELL := /bin/bash
CARGO ?= cargo
IOB := target/release/iob

.PHONY: setup build run test test-fast lint parity parity-reference bench bench-env bench-e2e curve sources dist image clean-cache help

help:
	@echo "make run     train IOB with a learner and 2 actors (configs/quickstart.toml)"
	@echo "make test    format check, clippy, and the whole test suite (what CI runs)"
	@echo "make test-fast  unit tests and the quick integration tests, for the edit-test loop"
	@echo "make setup   install libtorch, MuJoCo and the Meta-World reference (idempotent)"
	@echo "make parity  the full Meta-World parity harness (all tasks, many seeds) and success rates"
	@echo "make parity-reference  success rates vs Python Meta-World on its pinned MuJoCo 3.3.0"
	@echo "make bench   the benchmarks (env, learner, transport); they print figures"
	@echo "make bench-env  env speed table: Rust vs Python Meta-World vs bare physics, all tasks"
	@echo "make bench-e2e  iob train vs a plain PyTorch trainer on Python Meta-World, same IOB maths (configs/bench-e2e-hammer.toml)"
	@echo "make curve   SAC vs IOB learning curve on push-back-v3 (2 seeds, about an hour on 2 cores)"
	@echo "make sources regenerate the distilled source zoo in sources/ (sources/README.md)"
	@echo "make image   the CPU container image of make dist, built by debootstrap + buildah (no daemon, no pull)"
	@echo "make dist    a relocatable install in dist/iob-<version>-linux-x86_64/ (bin/, lib/; DIST_FLAGS=--cuda for the CUDA backend)"

setup:
	@bash deploy/setup.sh

build: setup
	$(CARGO) build --release --bins

# A relocatable install (bin/, lib/, share/): deploy/dist.sh's header says what is in it.
dist: build
	bash deploy/dist.sh $(DIST_FLAGS)

# The CPU container image of that install, without a Docker daemon or a pull (root,
# debootstrap, buildah): deploy/image.sh's header says how to run it.
image: dist
	bash deploy/image.sh $(IMAGE_FLAGS)

run: build
	$(IOB) launch --config configs/quickstart.toml

lint: setup
	$(CARGO) fmt --all --check
	$(CARGO) clippy --release --workspace --all-targets -- -D warnings

test: lint
	$(CARGO) test --release --workspace --lib --bins --tests

# The edit-test loop: every crate's unit tests plus the integration tests that need no
# training run, no second process and no Python (the full suite is `make test`).
test-fast: setup
	$(CARGO) test --release --workspace --lib --bins
	$(CARGO) test --release -p iob-agent --test core
	$(CARGO) test --release -p iob-runtime --test rejects
	$(CARGO) test --release -p iob --test cli --test report --test scripted_policies --test module_graph

parity: build
	"$$(bash deploy/setup.sh --print-python)" tests/parity/parity.py --iob $(IOB) --seeds 50 --steps 200
	"$$(bash deploy/setup.sh --print-python)" tests/parity/success_rates.py --iob $(IOB) --episodes 200

parity-reference: build
	@bash deploy/setup.sh --reference
	"$$(bash deploy/setup.sh --print-python)" tests/parity/success_rates.py --iob $(IOB) --episodes 200 \
		--reference-python "$$(bash deploy/setup.sh --print-reference-python)"

bench: build
	$(IOB) env bench --task push-v3 --steps 20000 --json
	$(IOB) bench learner --json

bench-env: build
	"$$(bash deploy/setup.sh --print-python)" tests/parity/bench_env.py --iob $(IOB) --rounds 3

bench-e2e: build
	$(IOB) train --config configs/bench-e2e-hammer.toml --out "$$(mktemp -d)/run" --json
	"$$(bash deploy/setup.sh --print-python)" crates/agent/bench/iob_train.py --task hammer-v3 --steps 6000 --json

curve: build
	bash deploy/curve.sh $(SEEDS)

sources: build
	bash deploy/sources.sh

clean-cache:
	@echo "removing $${IOB_CACHE_DIR:-$$HOME/.cache/iob}"; rm -rf "$${IOB_CACHE_DIR:-$$HOME/.cache/iob}"

# The two commands a newcomer needs: `make run` and `make test`. Each builds its own virtual
# environment in .venv from pyproject.toml; nothing has to be installed by hand.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: browser check compose-smoke install run unit-fp-generic results-pf results-slam results-speed results-nees results-link results-live results-view results-record results-chaos results-fleet results-real test lint typecheck unit clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "pcsa-link needs Python >= 3.11, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

# The main job: the whole live stack on this machine (Zenoh hub, link, robot, teleop
# autopilot, estimator with its API on :8000) until Ctrl-C. ARGS adds options, for example
# make run ARGS="--time-scale 4 --downlink wifi-edge".
run: install
	$(BIN)/pcsa-link up $(ARGS)

# Regenerates docs/results-pf.md, its figures and JSON (about 10 minutes on 2 cores).
results-pf: install
	$(BIN)/pcsa-link bench pf --json docs/results/pf.json --plot docs/figures --report docs/results-pf.md

# Regenerates docs/results-slam.md with its figures and JSON (about 30 minutes on 2 cores);
# TUM trajectories of seed 0 go to out/tum for evo_ape. Then the same algorithms with unknown
# data association, each paired with its known-association run (docs/results-slam-unknown.md,
# about 8 minutes).
# A running stack fuzzed on every API and Zenoh key (about a minute); exits non-zero if anything broke.
results-chaos: install
	$(BIN)/pcsa-link bench chaos --json docs/results/chaos.json --report docs/results-chaos.md

results-slam: install
	$(BIN)/pcsa-link bench slam --json docs/results/slam.json --plot docs/figures --tum out/tum --report docs/results-slam.md
	$(BIN)/pcsa-link bench slam --association unknown --sweep-seeds 0 --json docs/results/slam-unknown.json --plot docs/figures/unknown --report docs/results-slam-unknown.md
	$(BIN)/pcsa-link bench slam --observe-every 9 --sweep-seeds 0 --scenarios bailey-webmap --algorithms fastslam2,pcsa-fastslam2,ekf-slam,isam2,dead-reckoning --json docs/results/slam-every9.json --report docs/results-slam-every9.md

# Speed and scale on one core (run on an idle machine; about 15 minutes).
results-speed: install
	$(BIN)/pcsa-link bench scale --json docs/results/scale.json --plot docs/figures --report docs/results-speed.md

# Consistency over the first minute, 20 seeds: FastSLAM 2.0 at N = 100 and 1000, EKF-SLAM,
# iSAM2 and dead reckoning.
results-nees: install
	$(BIN)/pcsa-link bench nees --algorithm fastslam2,ekf-slam,isam2,dead-reckoning --plot docs/figures/slam_nees.png --report docs/results-nees.md

# The link emulator's added latency and highest sustained rate (run on an idle machine).
results-link: install
	$(BIN)/pcsa-link bench link --json docs/results/link.json --report docs/results-link.md

# The live system's speed: command latency, estimator real-time factor, pose API latency,
# paced and under wrk -t1 -c8 (Debian's wrk: apt-get install wrk) (stacks one after another;
# run on an idle machine).
results-live: install
	$(BIN)/pcsa-link bench live --security both --clock both --repeats 6 --json docs/results/live.json --report docs/results-live.md
	$(BIN)/pcsa-link bench live --algorithm isam2 --json docs/results/live-isam2.json --report docs/results-live-isam2.md
	$(BIN)/pcsa-link bench live --protocol both --repeats 6 --json docs/results/live-ros2.json --report docs/results-live-ros2.md

# What watching costs: the live map in Chromium and a Foxglove client attached against not
# (needs Debian's chromium: make browser installs it; run on an idle machine).
results-view: install
	$(BIN)/pcsa-link bench view --json docs/results/view.json --report docs/results-view.md

# A fleet on this machine: fleets of 8 … 48 robots at 1× (PCSA-FastSLAM 2.0, N = 100, two
# shards), the pose API under wrk (Debian's wrk: apt-get install wrk), three failovers, and
# two A/Bs at 8 robots (batched telemetry, signed commands); about twenty minutes, on an idle
# machine.
results-fleet: install
	$(BIN)/pcsa-link bench fleet --robots 8 16 24 32 40 48 --ab-batch 8 --ab-commands 8 --json docs/results/fleet.json --plot docs/figures --report docs/results-fleet.md

# Real robots (UTIAS MRCLAM): the noise was tuned on run 6 (docs/results-real-run6.md), the
# figures are reported on run 7. MRCLAM is where the run folders are (README, "Real robots").
MRCLAM ?= data/mrclam
results-real: install
	$(BIN)/pcsa-link bench real $(MRCLAM)/MRCLAM_Dataset6 --no-progress --json docs/results/real-run6.json --plot docs/figures --report docs/results-real-run6.md
	$(BIN)/pcsa-link bench real $(MRCLAM)/MRCLAM_Dataset7 --no-progress --json docs/results/real-run7.json --plot docs/figures --report docs/results-real.md

# Recorder throughput and replay speed (run on an idle machine).
results-record: install
	$(BIN)/pcsa-link bench record --json docs/results/record.json --report docs/results-record.md

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: install
	$(BIN)/mypy

# pytest's exit code 5 (no tests collected) is not a failure of the suite.
PYTEST_NO_TESTS_OK = rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest collected no tests"; exit 0; fi; exit $$rc
unit: install
	$(BIN)/python -m pytest -m "not browser"; $(PYTEST_NO_TESTS_OK)

# The suite but its integration tests again, in a second floating-point environment: numba
# compiling for the generic CPU of this architecture (no AVX, FMA…) into a cache of its own,
# and numpy with every SIMD kernel it dispatches at run time disabled (its baseline only).
# Round-off then differs from the first run's, so a test that hinged on one seed's trajectory
# through a chaotic filter would fail in one of the two.
NUMPY_DISPATCH = $$($(BIN)/python -c 'import numpy._core._multiarray_umath as m; print(" ".join(m.__cpu_dispatch__))')
unit-fp-generic: install
	NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$(VENV)/numba-cache-generic \
	NPY_DISABLE_CPU_FEATURES="$(NUMPY_DISPATCH)" \
	$(BIN)/python -m pytest -m "not integration and not browser" -p no:cacheprovider; $(PYTEST_NO_TESTS_OK)

# The live page in a real browser: Debian's Chromium (installed if missing: root or sudo),
# headless, driven by Playwright; a screenshot is kept in out/test-artifacts/.
browser: install
	ci/browser.sh

# The docker compose smoke test with a real Docker Engine (installs docker.io from Debian and
# starts dockerd when root; Compose v2 from the venv).
compose-smoke: install
	ci/compose-smoke.sh

# Each step in turn; a failure names its step and the steps that did not run.
TEST_STEPS = lint typecheck unit unit-fp-generic browser compose-smoke
test: install
	@ci/run-steps.sh $(TEST_STEPS)

# Everything but the compose smoke test (no root needed).
check: install
	@ci/run-steps.sh lint typecheck unit unit-fp-generic

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis

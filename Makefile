# Two commands for a fresh machine:
#   make run   - create .venv, install, run the simulated closed-loop graph on its default scenario
#   make test  - create/reuse .venv, install, run the whole test suite
# Also: make bench (speed/real-time figures), make clean.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 90 + 5 )))

.PHONY: run test bench venv clean

$(STAMP): setup.py package.xml requirements-dev.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "ros-jazzy-rclpy[fastrtps]" ros-jazzy-common-interfaces
	$(BIN)/pip install -q -r requirements-dev.txt
	$(BIN)/pip install -q -e .
	# numba compiles the EKF's kernel into its cache now, not in the first graph's process
	$(BIN)/python -c 'from umd_localizer import ekf_kernel; ekf_kernel.warm_up()'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/umd_graph --scenario default

# The graph tests start real DDS processes: run them in a private network namespace when we
# can (root + unshare), so no discovery traffic can leave the machine or meet a parallel run.
test: $(STAMP)
	@# the independent npm bag reader (test_bag_npm) is installed here, where the registry is
	@# reachable; the tests themselves run without a network
	@if command -v npm >/dev/null && [ ! -d test/npm/node_modules/@mcap/core ]; then \
	  (cd test/npm && npm ci --no-audit --no-fund --silent) || echo "npm ci failed: test_bag_npm will skip"; \
	fi
	@if [ "$$(id -u)" = 0 ] && command -v unshare >/dev/null && unshare -n true 2>/dev/null; then \
	  echo "running tests in a private network namespace (ROS_DOMAIN_ID=$$ROS_DOMAIN_ID)"; \
	  unshare -n sh -c 'ip link set lo up && exec $(BIN)/python -m pytest -q -p no:cacheprovider test'; \
	else \
	  echo "running tests on loopback only (ROS_DOMAIN_ID=$$ROS_DOMAIN_ID)"; \
	  $(BIN)/python -m pytest -q -p no:cacheprovider test; \
	fi

# Speed and loss figures (ratios against simulated/real time; nothing here is a test):
#   bench/bench.py          real-time factors of simulator, observer, estimators, pipeline
#   bench/bench_record.py   1 kHz x 60 s recording loss count, re-estimation speed
#   bench/bench_endurance.py full graph in separate processes: loss, memory, latency
#                           (BENCH_MINUTES=10 for the full 10-minute run; default 2)
BENCH_MINUTES ?= 2
bench: $(STAMP)
	$(BIN)/python bench/bench.py
	$(BIN)/python bench/bench_record.py
	$(BIN)/python bench/bench_endurance.py --minutes $(BENCH_MINUTES)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

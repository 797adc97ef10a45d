# The two commands of the README. Both set up what they need first (idempotent, seconds when done).
VENV ?= $(CURDIR)/.venv
PY := $(VENV)/bin/python
SCENARIO ?= config/scenarios/paper_static.yaml
RUN_ARGS ?=
TEST_ARGS ?=
# Where an apt install of ROS 2 Jazzy exists, its environment is loaded first.
ROS_ENV := if [ -f /opt/ros/jazzy/setup.bash ]; then set +u; . /opt/ros/jazzy/setup.bash; fi;

.PHONY: run test setup lock lock-check lint bench clean

# The venv, from the lock (requirements-py.lock, and requirements.lock without /opt/ros/jazzy).
setup:
	@IOCS_VENV=$(VENV) bash scripts/bootstrap.sh

# The lock (docs/setup.md). `make lock` resolves requirements.txt and requirements-py.txt (the lower
# bounds, edited by hand) again with uv for CPython 3.11 on manylinux x86_64, into requirements.lock and
# requirements-py.lock (exact versions, sha256 hashes) and prints what changed. UPGRADE=1 (default):
# the newest versions the inputs allow; UPGRADE=0: keep the locked versions where the inputs allow
# them (after adding a package). uv is installed on demand into $(LOCK_TOOLS), apart from the venv.
# Afterwards: `make setup lock-check test`, read the changes, commit the inputs and both locks.
# `make lock-check`: the venv's pip freeze equals the lock, the lock was made from the inputs, and
# every package.xml and setup.py declares what its package imports (scripts/check_manifests.py).
LOCK_TOOLS ?= $(VENV)/.lock-tools
UV_VERSION := 0.13.15
UPGRADE ?= 1

lock:
	@if [ "$$($(LOCK_TOOLS)/bin/uv --version 2>/dev/null | cut -d' ' -f2)" != "$(UV_VERSION)" ]; then \
	  echo "[lock] installing uv $(UV_VERSION) into $(LOCK_TOOLS)" >&2; \
	  python3 -m venv $(LOCK_TOOLS) && \
	  $(LOCK_TOOLS)/bin/python -m pip install -q --disable-pip-version-check uv==$(UV_VERSION); fi
	@python3 scripts/lock.py compile --uv $(LOCK_TOOLS)/bin/uv $(if $(filter 1,$(UPGRADE)),--upgrade)

lock-check: setup
	@$(PY) scripts/lock.py stale && $(PY) scripts/lock.py check $(if $(wildcard /opt/ros/jazzy/setup.bash),--no-ros) \
	  && $(PY) scripts/check_manifests.py

run: setup
	@$(ROS_ENV) $(VENV)/bin/iocs run $(SCENARIO) $(RUN_ARGS)

# After the tests, Fast DDS shared-memory segments left by processes the tests killed on purpose
# (SIGKILL tests) are removed; `fastdds shm clean` only touches segments no process holds.
test: setup
	@$(ROS_ENV) $(PY) -m pytest $(TEST_ARGS); rc=$$?; \
	  PATH=$(VENV)/bin:$$PATH fastdds shm clean >/dev/null 2>&1 || true; exit $$rc

lint: setup
	@$(PY) -m ruff check src tests bench

bench: setup
	@$(ROS_ENV) $(PY) bench/lockstep_speed.py && $(ROS_ENV) $(PY) bench/free_running_latency.py && $(PY) bench/sweep_c.py && $(PY) bench/epuck_link.py && $(PY) bench/vision_detect.py && $(PY) bench/image_transport.py

clean:
	rm -rf $(VENV) runs .pytest_cache

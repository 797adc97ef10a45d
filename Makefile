# The two commands of the README. Both set up what they need first (idempotent, seconds when done).
VENV ?= $(CURDIR)/.venv
PY := $(VENV)/bin/python
SCENARIO ?= config/scenarios/paper_static.yaml
RUN_ARGS ?=
TEST_ARGS ?=
# Where an apt install of ROS 2 Jazzy exists, its environment is loaded first.
ROS_ENV := if [ -f /opt/ros/jazzy/setup.bash ]; then set +u; . /opt/ros/jazzy/setup.bash; fi;

.PHONY: run test setup lint bench clean

setup:
	@IOCS_VENV=$(VENV) bash scripts/bootstrap.sh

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

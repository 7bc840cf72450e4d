# Two commands on a fresh machine:  make demo  (the main job)  and  make test  (the whole suite).
# make demo builds .venv from requirements/runtime.lock (install_requires + the jit, viz, sim and
# figures extras: no test-only package); make test builds .venv-test from requirements/test.lock
# (every extra and the test tools). ROS processes run in a loopback-only netns.
PYTHON ?= python3
VENV   ?= .venv
TVENV  ?= .venv-test
PY     := $(VENV)/bin/python
TPY    := $(TVENV)/bin/python
STAMP  := $(VENV)/.ledyn-installed
TSTAMP := $(TVENV)/.ledyn-installed
NETNS  := scripts/netns-run
PACKAGING := setup.py setup.cfg pyproject.toml package.xml ledyn_ros/executables.py
PIP    := -m pip install --quiet --disable-pip-version-check
# pytest-xdist workers of make test (0: one process)
TEST_WORKERS ?= 2
DEMO_ARGS ?=            # options of ledyn_ros.experiments.demo (doc/demo.md), e.g. DEMO_ARGS='--arms stanford'

.PHONY: venv venv-test test demo bench locks clean

venv: $(STAMP)

venv-test: $(TSTAMP)

$(STAMP): requirements/runtime.lock $(PACKAGING)
	$(PYTHON) -m venv $(VENV)
	$(PY) $(PIP) -r requirements/runtime.lock
	$(PY) $(PIP) --no-deps --no-build-isolation -e .
	touch $@

$(TSTAMP): requirements/test.lock $(PACKAGING)
	$(PYTHON) -m venv $(TVENV)
	$(TPY) $(PIP) -r requirements/test.lock
	$(TPY) $(PIP) --no-deps --no-build-isolation -e .
	touch $@

test: $(TSTAMP)
	$(NETNS) $(TPY) -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) test

demo: $(STAMP)
	$(NETNS) $(PY) -m ledyn_ros.experiments.demo $(DEMO_ARGS)

bench: $(TSTAMP)
	$(NETNS) $(TPY) benchmarks/run_all.py

# both locks against setup.py and package.xml (the closure of what they name, nothing else)
locks: $(TSTAMP)
	$(TPY) scripts/locks.py

clean:
	rm -rf $(VENV) $(TVENV) build install log out

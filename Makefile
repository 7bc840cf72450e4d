# Two commands on a fresh machine:  make demo  (the main job)  and  make test  (the whole suite).
# Both build .venv from the pinned requirements.lock first; ROS processes run in a loopback-only netns.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ledyn-installed
NETNS  := scripts/netns-run
DEMO_ARGS ?=            # options of ledyn_ros.experiments.demo (doc/demo.md), e.g. DEMO_ARGS='--arms stanford'

.PHONY: venv test demo bench clean

venv: $(STAMP)

$(STAMP): requirements.lock setup.py setup.cfg pyproject.toml package.xml ledyn_ros/executables.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $@

test: $(STAMP)
	$(NETNS) $(PY) -m pytest -q -p no:cacheprovider test

demo: $(STAMP)
	$(NETNS) $(PY) -m ledyn_ros.experiments.demo $(DEMO_ARGS)

bench: $(STAMP)
	$(NETNS) $(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) build install log out

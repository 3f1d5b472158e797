# Two commands on a fresh machine (Python 3.11 and the package registries only):
#   make demo   the main job
#   make test   the whole test suite
#   make check  the unit tests only (no processes, no DDS), on both cores
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST


.PHONY: venv kernels demo test check clean

venv: $(STAMP) kernels

$(STAMP): requirements.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@# setup.cfg puts console scripts in lib/prb_estimator (ament layout); expose them on the venv's PATH
	for f in $(VENV)/lib/prb_estimator/*; do ln -sf "$$(realpath $$f)" $(VENV)/bin/; done
	touch $(STAMP)

# the estimate kernels compiled into numba's on-disk cache (again only where a kernel's source
# changed; a second or so otherwise): no test or demo compiles them
kernels: $(STAMP)
	$(PY) -m prb_estimator.core.compiled

demo: kernels
	$(PY) -m prb_estimator.cli.main demo --out out/demo

# the unit tests on both cores, then the graph tests one at a time (they run a real-time DDS
# graph); the graph tests run also when a unit test failed, and either failing fails the target
test: kernels
	$(PY) -m pytest -q -m "not graph" -n 2 test; unit=$$?; \
	$(PY) -m pytest -q -m graph --durations=15 test && exit $$unit

check: kernels
	$(PY) -m pytest -q -m "not graph" -n 2 test

clean:
	rm -rf $(VENV) build install log out

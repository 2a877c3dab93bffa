# The two commands of the README:  make demo  (main job)  and  make test  (CI runs this).
# Both create or reuse .venv and install everything from this project's own files.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -ec
QUIET := { grep -v "^WARNING: Location" || true; }
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: venv demo test lint pytest bench bags sysdeps clean

$(STAMP): requirements.txt requirements-dev.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip 2>&1 | $(QUIET)
	$(PY) -m pip install -q -r requirements-dev.txt 2>&1 | $(QUIET)
	$(PY) -m pip install -q --no-deps --no-build-isolation -e . 2>&1 | $(QUIET)
	$(PY) -c "import rclpy, rosbags, rerun, numba, orbiter_ros"
	@# numba compiles the model's kernels once (~1.5 min on 2 cores), here rather than in the first run
	$(VENV)/bin/orbiter compile
	@touch $@

venv: $(STAMP)

# System packages (Debian): the Vulkan software renderer for headless Rerun screenshots.
sysdeps:
	@bash tools/sysdeps.sh

demo: venv
	$(VENV)/bin/orbiter modes
	$(VENV)/bin/orbiter replay --out $(OUT)/replay/steady-high-load-a --force

lint: venv
	$(VENV)/bin/ruff check orbiter_ros test bench
	$(VENV)/bin/mypy orbiter_ros bench

# Two workers (pytest-xdist), each test file on one of them: much of the suite waits (DDS discovery, nodes
# starting, a viewer), so two run in ~60 % of the time of one. Each worker has ROS domains of its own.
pytest: venv sysdeps
	$(PY) -m pytest -q -n 2 --dist loadfile --durations=15 test

# pytest exits 5 when it collects no test: make then fails, and so does CI.
test: lint pytest

# Regenerate the bundled SYNTHETIC rig bags (bags/<scenario>/ + bags/<scenario>.json); deterministic.
bags: venv
	$(VENV)/bin/orbiter rig-sim --all --out-dir bags --force

bench: venv
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build install log $(OUT) .pytest_cache .mypy_cache .ruff_cache

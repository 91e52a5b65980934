# Project venv, demo, tests and benchmarks for piezo_control.
# Everything runs from the project's own venv at .venv (built from PyPI only).

SHELL := /bin/bash
.DEFAULT_GOAL := test

VENV       := .venv
BOOT_PY    := $(shell command -v python3.11 2>/dev/null || command -v python3)
PY         := $(VENV)/bin/python
PIP        := $(PY) -m pip
PIP_VERSION ?= 26.3
STAMP      := $(VENV)/.installed
DATA_STAMP := $(VENV)/.data-installed
DATA_FILES := package.xml resource/piezo_control $(wildcard config/*.yaml config/*.npz launch/*.launch.py)
TEST_TIMEOUT ?= 300
PYTEST_ARGS ?=

# Every console script of the package lands in .venv/bin.
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
# Keep DDS traffic on this host, on a random domain unless one is given.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
ifeq ($(origin ROS_DOMAIN_ID),undefined)
ROS_DOMAIN_ID := $(shell shuf -i 1-100 -n 1)
endif
export ROS_DOMAIN_ID
export PYTHONUNBUFFERED := 1
# The ROS wheels do not set AMENT_PREFIX_PATH; the venv itself is an ament prefix
# (share/ament_index/...), and piezo_control's data files are installed there too.
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)

.PHONY: venv demo test bench bench-diagnose clean distclean

venv: $(STAMP) $(DATA_STAMP)

$(PY):
	$(BOOT_PY) -m venv $(VENV)

# Re-installs when the dependency pins or the package metadata change.
$(STAMP): $(PY) requirements.txt constraints.txt setup.py setup.cfg package.xml
	$(PIP) install --quiet --upgrade pip==$(PIP_VERSION)
	$(PIP) install --quiet -r requirements.txt -c constraints.txt
	$(PIP) install --quiet --no-deps -e .
	@test -x $(VENV)/bin/piezo-launch || { echo "console scripts did not land in $(VENV)/bin" >&2; exit 1; }
	touch $@

# Editable (PEP 660) installs skip setup.py's data_files, so copy them into the
# venv prefix (share/piezo_control/..., the ament index marker) the way colcon does.
$(DATA_STAMP): $(STAMP) $(DATA_FILES) setup.py
	$(PY) -W ignore setup.py --quiet install_data --install-dir $(VENV) --force
	touch $@

demo: venv
	$(VENV)/bin/piezo-launch config/demo.yaml --out runs/demo
	$(VENV)/bin/piezo-analyze runs/demo/bag --out runs/demo

test: venv
	$(PY) -m pytest -q --timeout=$(TEST_TIMEOUT) $(PYTEST_ARGS) test

bench: venv
	$(VENV)/bin/piezo-bench graph
	$(VENV)/bin/piezo-bench table3 --out runs/table3

# the diagnosis proof on concealed effects (default grid, ~25 min on 2 cores)
bench-diagnose: venv
	$(VENV)/bin/piezo-bench diagnose --out runs/diagnose

clean:
	rm -rf build install log runs/demo runs/table3 runs/diagnose .pytest_cache *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)

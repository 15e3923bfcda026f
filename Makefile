# Two commands for a newcomer: `make demo` and `make test`. Both create .venv and install
# the pinned dependencies (requirements.txt, which includes requirements/*.txt) and this
# package (editable) first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# DDS traffic stays on this machine; every make invocation picks its own domain id
# (1..101, dnc_mpc_ros/discovery.py) unless the caller set one; child processes inherit it.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell $(PYTHON) dnc_mpc_ros/discovery.py)
export MPLBACKEND := Agg

.PHONY: venv demo academic vehicle test bench clean

venv: $(STAMP)

$(STAMP): requirements.txt $(wildcard requirements/*.txt) setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements.txt
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dnc-mpc run

academic: $(STAMP)
	$(BIN)/dnc-mpc academic --out runs/academic

vehicle: $(STAMP)
	$(BIN)/dnc-mpc vehicle --json runs/vehicle_inprocess.json

test: $(STAMP)
	$(BIN)/python -m pytest -q test

bench: $(STAMP)
	$(BIN)/dnc-mpc bench

clean:
	rm -rf $(VENV) build install log runs .pytest_cache

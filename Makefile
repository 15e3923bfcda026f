# Two commands for a newcomer: `make demo` and `make test`. Both create .venv and install
# the pinned dependencies (requirements.txt, which includes requirements/*.txt) and this
# package (editable) first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# DDS traffic stays on this machine; every make invocation picks its own domain id
# (1..50, dnc_mpc_ros/domain_id.py; the fault cases take 51..101) unless the caller set one;
# child processes inherit it.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell $(PYTHON) dnc_mpc_ros/domain_id.py)
export MPLBACKEND := Agg

.PHONY: venv demo academic vehicle check test bench mutate mutate-report clean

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

# The fast tier (docs/testing.md, "Test tiers"): the core, the vehicle and the node logic, no
# ROS process, no fault suite, no soak, no network namespace, no large design.
CHECK_MARKERS := not (slow or ros or faults or soak or netns)

check: $(STAMP)
	$(BIN)/python -m pytest -q -m '$(CHECK_MARKERS)' test

test: $(STAMP)
	$(BIN)/python -m pytest -q test

bench: $(STAMP)
	$(BIN)/dnc-mpc bench

# Mutation testing (docs/testing.md): mutmut mutates the numerical core, the vehicle controller
# and the vehicle model's steady state and linearization ([mutmut] in setup.cfg) and runs the
# fast tier against each mutant. Results accumulate in mutants/: a run stops after
# MUTATE_BUDGET minutes (0: none) and the next one goes on with the mutants not yet checked
# and with those whose function or tests changed. The report goes to $(MUTATE_OUT).
# MUTANTS= names or globs limits the run, e.g. MUTANTS='dnc_mpc_ros.core.costs.*'.
MUTATE_TESTS := test/test_core.py test/test_chordal.py test/test_block_radius.py \
	test/test_design_fallback.py test/test_invariant_scale.py test/test_qp_backends.py \
	test/test_validation.py test/test_vehicle_model.py test/test_vehicle_controller.py \
	test/test_errors.py test/test_envelope.py $(wildcard test/test_definitions*.py)
MUTATE_OUT    ?= runs/mutation
MUTATE_JOBS   ?= 2
MUTATE_BUDGET ?= 90
MUTANTS       ?=

# one BLAS thread per worker (2 workers on 2 cores); no DNC_MPC_CACHE_DIR, so that conftest
# gives each mutant's pytest session its own empty design cache, under a TMPDIR of the run;
# bytecode written (the mutated modules are 10 MB of source: compiling them anew in every
# mutant's process took 6 s); at the budget mutmut gets Ctrl-C (it stops its workers and
# keeps every verdict it has)
mutate: $(STAMP)
	mkdir -p mutants $(MUTATE_OUT)/tmp
	printf '%s\n' $(MUTATE_TESTS) > mutants/fast_tier.args
	env -u DNC_MPC_CACHE_DIR -u PYTHONDONTWRITEBYTECODE \
	    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \
	    TMPDIR=$(CURDIR)/$(MUTATE_OUT)/tmp \
	    timeout --foreground -s INT $(MUTATE_BUDGET)m \
	    $(BIN)/mutmut run --max-children $(MUTATE_JOBS) $(MUTANTS) || [ $$? -eq 124 ]
	rm -rf $(MUTATE_OUT)/tmp
	$(BIN)/python tools/mutation_report.py --out $(MUTATE_OUT)

mutate-report: $(STAMP)
	$(BIN)/python tools/mutation_report.py --out $(MUTATE_OUT)

clean:
	rm -rf $(VENV) build install log runs .pytest_cache mutants

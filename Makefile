# One-command set-up: `make test` and `make demo` work on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
PACKAGES := src/fleet_common src/fsmc_dynamics src/fsmc_controller src/formation_planner src/fleet_bringup
# Hard network rule: loopback discovery only, on a domain id chosen per process tree.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MPLBACKEND := Agg
export OPENBLAS_NUM_THREADS := 1

.PHONY: setup check test demo bench soak clean

setup: $(STAMP)

$(STAMP): requirements.txt $(foreach p,$(PACKAGES),$(p)/setup.py $(p)/package.xml)
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "python3 >= 3.11 required, found " + sys.version'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade 'pip==25.3'
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-build-isolation $(foreach p,$(PACKAGES),-e $(p))
	$(BIN)/python -m fleet_bringup.warmup
	touch $(STAMP)

# the fast layer: the linter, then the tests that neither start processes nor join a ROS graph
check: setup
	$(BIN)/ruff check src tests
	$(BIN)/python -m pytest tests -q -ra -p no:cacheprovider --timeout=300 -m "not ros"

test: setup
	$(BIN)/ruff check src tests
	$(BIN)/python -m pytest tests -q -ra -p no:cacheprovider --timeout=900

demo: setup
	rm -rf runs/demo
	$(BIN)/fleet run paper_formation --out runs/demo --record

bench: setup
	$(BIN)/python -m fleet_bringup.bench --out runs/bench

# the soak test of the suite, for 600 simulated seconds instead of 30 (44 min here)
soak: setup
	FLEET_SOAK_SECONDS=600 $(BIN)/python -m pytest tests/test_soak.py -q -s -p no:cacheprovider --timeout=7200

clean:
	rm -rf $(VENV) runs

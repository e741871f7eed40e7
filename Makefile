# Two commands set everything up on a fresh machine:
#   make demo   creates .venv, installs aptlab and runs its main job on embedded defaults
#   make test   creates .venv with the test extras and runs the whole suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/aptlab design --out demo-out/design
	mkdir -p demo-out/incoming
	$(BIN)/aptlab simulate --scenario data/scenarios/rough_road.toml --duration 30 -o demo-out/incoming/rough_road.mcap
	$(BIN)/aptlab simulate --scenario data/scenarios/sideslip_3deg_10mps.toml --duration 30 -o demo-out/incoming/sideslip_3deg.mcap
	$(BIN)/aptlab simulate --scenario data/scenarios/iso8608_class_c.toml --duration 30 -o demo-out/incoming/iso8608_c.mcap
	$(BIN)/aptlab inspect demo-out/incoming/rough_road.mcap
	$(BIN)/aptlab nightly demo-out/incoming --store demo-out/store
	$(BIN)/aptlab damage --store demo-out/store --top 3
	$(BIN)/aptlab replay demo-out/incoming/rough_road.mcap -o demo-out/rough_road.rrd
	@echo "demo: design figures in demo-out/design/; a simulated night in demo-out/incoming/, processed"
	@echo "      into demo-out/store/ (catalog, Parquet, recordings, reports/*/index.html);"
	@echo "      open the replay with: .venv/bin/rerun demo-out/rough_road.rrd"

# two workers, one test file each at a time (its module fixtures built once): the
# tests' own times add up to 13.6 min, the suite took 7.7 min on two cores
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	status=0; for b in benchmarks/*.py; do $(BIN)/python $$b || status=1; done; exit $$status

clean:
	rm -rf $(VENV) demo-out .pytest_cache .hypothesis

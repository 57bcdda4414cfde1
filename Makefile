# The two commands of the README. Each one sets itself up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
RAW    ?= data/raw/sample
OUT    ?= reports/sample
CONFIG ?= configs/campaigns/sample.toml

.PHONY: run test bench bench-runner bench-memory bench-monitor bench-coverage sample clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Re-install whenever pyproject.toml changes.
$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed-run

## make run: install, then process the bundled sample campaign into reports/
run: $(VENV)/.installed-run
	$(BIN)/fieldtest run $(RAW) --out $(OUT) --config $(CONFIG)

## make test: install with the test extras, check the layer contracts, run the suite on one
## worker per core, up to TEST_WORKERS (pytest-xdist; the tests that start process pools, in
## the group `process_pools`, all go to one worker, one after another)
## The suite starts some hundreds of fieldtest commands. Their compiled bytecode is kept in
## $(VENV)/pycache, never beside the sources, even where PYTHONDONTWRITEBYTECODE is set:
## otherwise each command compiles fieldtest's modules again (about 0.4 s).
TEST_WORKERS ?= 4
BYTECODE := env -u PYTHONDONTWRITEBYTECODE PYTHONPYCACHEPREFIX=$(abspath $(VENV))/pycache
test: $(VENV)/.installed-test
	$(BIN)/lint-imports
	$(BYTECODE) $(BIN)/python -m pytest -n auto --maxprocesses $(TEST_WORKERS) --dist loadgroup

## make bench: throughput of each stage on a simulated one-hour run, the side-by-side ratios
## (notebook, its CPU time, CSV floor, PDF, --jobs 2 beside two --jobs 1 commands at once), every
## results.json number against the last commit that changed a number on purpose
## (NUMBERS_BASELINE: the clock's part of the intervals, then true time's wording, then the sync
## method in words in the reason for leaving a run out of the pooling), and ingest of every format
## beside the commit before the readers package (BENCH_BASELINE)
BENCH_BASELINE ?= 6887ed9
NUMBERS_BASELINE ?= fefecc0
bench: $(VENV)/.installed-test
	$(BIN)/python bench/bench_pipeline.py
	$(BIN)/python bench/bench_runner.py --pdf --capacity
	$(BIN)/python bench/same_numbers.py --baseline $(NUMBERS_BASELINE)
	$(BIN)/python bench/bench_ingest.py --baseline $(BENCH_BASELINE)

## make bench-runner: warm re-run and --jobs 2 against a cold --jobs 1 run
bench-runner: $(VENV)/.installed-test
	$(BIN)/python bench/bench_runner.py

## make bench-memory: peak memory of whole runs (reports on) on 1, 8 and 24 h logs, of predict on 24 h of
## posture, and one hour in small blocks against the same hour held whole
bench-memory: $(VENV)/.installed-test
	$(BIN)/python bench/bench_memory.py

## make bench-monitor: the live monitor on a simulated 24-hour log: speed and memory
bench-monitor: $(VENV)/.installed-test
	$(BIN)/python bench/bench_monitor.py --hours 24

## make bench-coverage: coverage of the C/E, pooled and prediction intervals on simulated runs
bench-coverage: $(VENV)/.installed-test
	$(BIN)/python bench/bench_coverage.py --trials 400

## make sample: regenerate the bundled sample campaign (deterministic)
sample: $(VENV)/.installed-run
	rm -rf $(RAW)
	$(BIN)/fieldtest simulate $(RAW) --scenario configs/scenarios/sample.toml

clean:
	rm -rf $(VENV) reports/*/

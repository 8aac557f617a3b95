# Quick start: `make demo` runs a paper scenario, `make test` runs the test suite.
# Both create (or reuse) the virtual environment in .venv and install what they need.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
DEMO ?= scenarios/paper/fig04_fixed_graph.yaml

.PHONY: demo test fuzz bench lint sysdeps clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

sysdeps:
	bash tools/system-deps.sh

demo: $(STAMP) sysdeps
	$(PY) -m coopsim run $(DEMO) --video

test: $(STAMP) sysdeps
	$(PY) -m pytest

# The property-based tests of tests/test_fuzz.py with many more examples than CI runs
# (new ones each time; a failure prints the input that caused it).
fuzz: $(STAMP)
	COOPSIM_FUZZ=long $(PY) -m pytest tests/test_fuzz.py -x

bench: $(STAMP)
	$(PY) benchmarks/bench_kinematic.py

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

clean:
	rm -rf renders/*/ .pytest_cache

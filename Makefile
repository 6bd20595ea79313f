# Quick start: `make demo` then `make test`; each sets up .venv on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
TEST_STAMP := $(VENV)/.installed-test-stamp

.PHONY: demo test bench install clean

# The CPU demo needs only the engine's own dependencies (no Rerun, no CUDA toolkit).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $(STAMP)

# The tests add pytest, hypothesis, rerun-sdk and NVVM (extra "test").
$(TEST_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e '.[test]'
	touch $(TEST_STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hetflow run dam-break --frames 200

# Test processes (pytest-xdist): one per core by default. A file's tests stay in one process
# (--dist loadfile): they share module fixtures (worlds run once) and compiled kernels; the
# kernel cache on disk is shared by all of them (systems/kcache.py).
TEST_JOBS ?= auto
test: $(TEST_STAMP)
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadfile --durations=15

bench: $(STAMP)
	$(VENV)/bin/hetflow bench fluid --particles 8192,65536

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

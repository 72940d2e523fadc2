# `make test` and `make demo` work on a fresh machine with only python3 and make:
# the first use creates .venv and installs the project with its test extra.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# The compiled kernels, again whenever a source they may be built from changed: a test process
# that compiles the batch kernel itself flies other last bits (fast-math) than the cache every
# other process loads, so tests that compare flights across processes need the cache filled first.
KERNELS := $(VENV)/.kernels-stamp
KERNEL_SOURCES := $(wildcard sitl/*.py companion/*.py companion/model/*.py)

.PHONY: test demo unit lint bench clean

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	# MAVProxy without its GUI dependencies (~1 GB otherwise); pymavlink/pyserial/numpy come from above.
	$(PY) -m pip install -q --no-deps mavproxy
	# numba's kernels compiled once here (minutes on a fresh machine), then loaded from its cache.
	$(VENV)/bin/mavftc-compile
	touch $(STAMP) $(KERNELS)

$(KERNELS): $(STAMP) $(KERNEL_SOURCES)
	$(VENV)/bin/mavftc-compile
	touch $(KERNELS)

lint: $(STAMP)
	$(VENV)/bin/ruff check sitl companion tools tests
	$(VENV)/bin/mypy sitl companion tools

test: lint $(KERNELS)
	$(PY) -m pytest

unit: $(KERNELS)
	$(PY) -m pytest tests/unit

demo: $(KERNELS)
	$(PY) -m tools.demo

bench: $(KERNELS)
	$(PY) -m tools.bench_sitl

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

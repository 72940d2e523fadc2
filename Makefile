# `make test` and `make demo` work on a fresh machine with only python3 and make:
# the first use creates .venv and installs the project with its test extra.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: test demo unit lint bench clean

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	# MAVProxy without its GUI dependencies (~1 GB otherwise); pymavlink/pyserial/numpy come from above.
	$(PY) -m pip install -q --no-deps mavproxy
	# numba's kernels compiled once here (minutes on a fresh machine), then loaded from its cache.
	$(VENV)/bin/mavftc-compile
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check sitl companion tools tests
	$(VENV)/bin/mypy sitl companion tools

test: lint
	$(PY) -m pytest

unit: $(STAMP)
	$(PY) -m pytest tests/unit

demo: $(STAMP)
	$(PY) -m tools.demo

bench: $(STAMP)
	$(PY) -m tools.bench_sitl

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

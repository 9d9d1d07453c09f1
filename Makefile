# Ariadne: `make demo` runs a mission in the simulator, `make test` runs the tests.
# Both set everything up first (virtual environment, packages, libusb-1.0-0 for Open3D).
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
JOBS ?= 2
# Bytecode of Ariadne's own modules, kept current before each run: with
# PYTHONDONTWRITEBYTECODE set (as on this project's machines) Python never caches it, and
# every mission compiled ~27k lines at start-up (~0.3 s CPU); 0.2 s when nothing changed.
PYC = @$(BIN)/python -m compileall -q behaviors mission perception planning trees >/dev/null

.PHONY: setup demo test check lint types bench clean

$(STAMP): pyproject.toml scripts/setup.sh scripts/build_ros2_interfaces.sh
	@VENV=$(VENV) scripts/setup.sh

setup: $(STAMP)

demo: $(STAMP)
	$(PYC)
	$(BIN)/ariadne run --world office --seed 1

test: $(STAMP)
	$(PYC)
	$(BIN)/python -m pytest -n $(JOBS) --dist loadgroup -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

types: $(STAMP)
	$(BIN)/mypy

check: lint types test

bench: $(STAMP)
	$(PYC)
	$(BIN)/python -m pytest tests/benchmarks --benchmark-enable --benchmark-only -p no:xdist -q

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

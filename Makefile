# Two commands do all the set-up: `make demo` (the main job) and `make test`. Both run `make setup`.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-stamp
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup demo test test-all bench-smoke lint format typecheck perf clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	./scripts/setup.sh
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/graspview demo --out out/demo

test: setup
	$(PY) -m pytest -q -m "not slow"

test-all: setup
	$(PY) -m pytest -q

# Every paper protocol at 2 trials per cell through the real pipeline (CI's smoke run).
bench-smoke: setup
	$(VENV)/bin/graspview bench all --trials 2 --workers 2 --out out/bench-smoke

lint: setup
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/ruff format --check src tests

format: setup
	$(VENV)/bin/ruff format src tests
	$(VENV)/bin/ruff check --fix src tests

typecheck: setup
	$(VENV)/bin/mypy

perf: setup
	$(VENV)/bin/graspview perf

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

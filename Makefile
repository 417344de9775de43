# One entry point for people: `make demo`, `make test`, `make lint`, `make bench`.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export OMP_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
export PYTHONHASHSEED := 0

.PHONY: install demo test test-slow lint bench clean

install: $(STAMP)

# Idempotent: re-runs only when pyproject.toml changes. torch==2.13.0 (a local CPU
# build) goes in first so nothing later pulls a CUDA build.
$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) on PATH"; exit 1; }
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev,cluster,video]'
	@touch $(STAMP)

demo: install
	$(BIN)/cadet run

test: install
	$(BIN)/python -m pytest -q

test-slow: install
	$(BIN)/python -m pytest -q -m slow

lint: install
	$(BIN)/ruff check cadet_ppl ocp sim2d viz tests examples
	$(BIN)/ruff format --check cadet_ppl ocp sim2d viz tests examples
	$(BIN)/mypy cadet_ppl ocp sim2d viz

bench: install
	@mkdir -p bench-results
	$(BIN)/cadet bench inference --json bench-results/inference.json
	$(BIN)/cadet bench mpc --json bench-results/mpc.json
	$(BIN)/cadet bench sim --json bench-results/sim.json

clean:
	rm -rf $(VENV) build *.egg-info bench-results

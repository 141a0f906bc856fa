# pinn_jax — every target sets up .venv/ first, so `make test` and `make demo` work on a fresh clone.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.install-stamp
# one BLAS/XLA thread per process: two single-threaded jobs on two cores is the fastest layout here
export XLA_FLAGS ?= --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1
export OMP_NUM_THREADS ?= 1

.PHONY: install test test-all lint demo train train-cstr train-electrochem evaluate mpc bench figures clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

test: install
	$(BIN)/python -m pytest -q

test-all: install
	$(BIN)/python -m pytest -q --runslow

lint: install
	$(BIN)/ruff check pinn_jax tests scripts

clean:
	rm -rf $(VENV) outputs multirun results .pytest_cache

# pinn_jax — every target sets up .venv/ first, so `make test` and `make demo` work on a fresh clone.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.install-stamp
# one BLAS/XLA thread per process: two single-threaded jobs on two cores is the fastest layout here
export XLA_FLAGS ?= --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1
export OMP_NUM_THREADS ?= 1
export JAX_PLATFORMS ?= cpu
export TF_CPP_MIN_LOG_LEVEL ?= 2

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

# Retrain both shipped models from the committed config: two single-threaded jobs, one per core.
train: install
	@mkdir -p models
	taskset -c 0 $(BIN)/python -m pinn_jax.train case=cstr out_dir=models/cstr \
		hydra.run.dir=outputs/train/cstr > models/train_cstr.log 2>&1 & \
	taskset -c 1 $(BIN)/python -m pinn_jax.train case=electrochem out_dir=models/electrochem \
		hydra.run.dir=outputs/train/electrochem > models/train_electrochem.log 2>&1 & \
	wait; tail -n 14 models/train_cstr.log models/train_electrochem.log; \
	test -f models/cstr/model.json && test -f models/electrochem/model.json

train-cstr: install
	$(BIN)/python -m pinn_jax.train case=cstr out_dir=models/cstr hydra.run.dir=outputs/train/cstr

train-electrochem: install
	$(BIN)/python -m pinn_jax.train case=electrochem out_dir=models/electrochem \
		hydra.run.dir=outputs/train/electrochem

lint: install
	$(BIN)/ruff check pinn_jax tests scripts

clean:
	rm -rf $(VENV) outputs multirun results .pytest_cache

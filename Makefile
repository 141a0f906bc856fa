# pinn_jax — every target sets up .venv/ first, so `make test` and `make demo` work on a fresh clone.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.install-stamp
# one BLAS/XLA thread per process: two single-threaded jobs on two cores is the fastest layout here
export XLA_FLAGS ?= --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export JAX_PLATFORMS ?= cpu
export TF_CPP_MIN_LOG_LEVEL ?= 2
# the four-tank example is a user plant outside the package: its module is found on PYTHONPATH
# and its case file through Hydra's --config-dir
FOURTANK := examples/fourtank
export PYTHONPATH := $(FOURTANK)$(if $(PYTHONPATH),:$(PYTHONPATH))
# the shipped models live inside the package (package data): make train writes them there
MODELS  := pinn_jax/models

# timed jobs run pinned to one core (no thread migration between the JAX dispatch and compute
# threads: a real-time controller is pinned too); without taskset they run unpinned
PIN     := $(shell command -v taskset >/dev/null 2>&1 && echo taskset -c 0)
PIN1    := $(shell command -v taskset >/dev/null 2>&1 && echo taskset -c 1)

.PHONY: install test test-all lint docs demo stress train train-cstr train-electrochem train-fourtank evaluate mpc bench study estimation scenarios tune mismatch mismatch-seeds plant-demo opcua-load clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev,peers,sweeps,interop,opcua]"
	touch $(STAMP)

# the tests run in TEST_JOBS single-threaded worker processes (pytest-xdist), one per core; the
# workers and the CLIs the tests start share one persistent XLA compilation cache in .venv/ (a
# program two tests build is compiled once; a fresh clone starts with an empty cache)
TEST_JOBS ?= 2
TEST_ENV  := JAX_COMPILATION_CACHE_DIR=$(abspath $(VENV))/jax-cache \
	JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0.05
test: install
	$(TEST_ENV) $(BIN)/python -m pytest -q -n $(TEST_JOBS) --durations=15

test-all: install
	$(TEST_ENV) $(BIN)/python -m pytest -q -n $(TEST_JOBS) --runslow

# Retrain the shipped models from the committed config into pinn_jax/models/, where the configs'
# model_dir models/<case> finds them: two single-threaded job chains, one per core (the CSTR,
# then the four-tank user plant, on one; the electrode on the other).
train: install
	@mkdir -p $(MODELS)
	(taskset -c 0 $(BIN)/python -m pinn_jax.train case=cstr out_dir=$(MODELS)/cstr \
		hydra.run.dir=outputs/train/cstr && \
	 taskset -c 0 $(BIN)/python -m pinn_jax.train --config-dir $(FOURTANK) case=fourtank \
		out_dir=$(MODELS)/fourtank hydra.run.dir=outputs/train/fourtank) \
		> $(MODELS)/train_cstr.log 2>&1 & \
	(taskset -c 1 $(BIN)/python -m pinn_jax.train case=electrochem out_dir=$(MODELS)/electrochem \
		hydra.run.dir=outputs/train/electrochem) > $(MODELS)/train_electrochem.log 2>&1 & \
	wait; tail -n 14 $(MODELS)/train_cstr.log $(MODELS)/train_electrochem.log; \
	test -f $(MODELS)/cstr/model.json && test -f $(MODELS)/electrochem/model.json && \
	test -f $(MODELS)/fourtank/model.json

train-cstr: install
	$(BIN)/python -m pinn_jax.train case=cstr out_dir=$(MODELS)/cstr hydra.run.dir=outputs/train/cstr

train-electrochem: install
	$(BIN)/python -m pinn_jax.train case=electrochem out_dir=$(MODELS)/electrochem \
		hydra.run.dir=outputs/train/electrochem

train-fourtank: install
	$(BIN)/python -m pinn_jax.train --config-dir $(FOURTANK) case=fourtank out_dir=$(MODELS)/fourtank \
		hydra.run.dir=outputs/train/fourtank

# The main job: closed-loop MPC with the shipped PINNs and with the true model, both cases.
demo: install
	$(PIN) $(BIN)/python scripts/demo.py --out results/demo

# Accuracy of the shipped models against the reference (JSON and figures into results/eval/).
evaluate: install
	$(BIN)/python -m pinn_jax.evaluate $(MODELS)/cstr --out results/eval/cstr
	$(BIN)/python -m pinn_jax.evaluate $(MODELS)/electrochem --out results/eval/electrochem
	$(BIN)/python -m pinn_jax.evaluate $(MODELS)/fourtank --system fourtank:make --out results/eval/fourtank

# One closed loop: make mpc CASE=cstr MODEL=pinn SEED=0  (CASE=fourtank: the example plant)
CASE  ?= cstr
MODEL ?= pinn
SEED  ?= 0
mpc: install
	$(BIN)/python -m pinn_jax.mpc --config-dir $(FOURTANK) case=$(CASE) model=$(MODEL) seed=$(SEED)

bench: install
	$(PIN) $(BIN)/python scripts/benchmark --out results --quick --train-steps 500

# The documentation site: the results pages regenerated from results/ (scripts/docs_results), then
# mkdocs with warnings as errors, into build/site/ (the docs extra installed into .venv first)
DOCS_STAMP := $(VENV)/.docs-stamp
$(DOCS_STAMP): pyproject.toml $(STAMP)
	$(BIN)/pip install --quiet -e ".[docs]"
	touch $(DOCS_STAMP)

docs: install $(DOCS_STAMP)
	$(BIN)/python scripts/docs_results
	$(BIN)/mkdocs build --strict --quiet

lint: install
	$(BIN)/ruff check pinn_jax tests scripts examples

clean:
	rm -rf $(VENV) outputs multirun results .pytest_cache

# Closed loops with unmeasured states (EKF and MHE, PINN vs true model, seeds 0-4; results/estimation/):
# the CSTR and the electrode on one core, the four-tank on the other (about 15 min)
estimation: install
	@mkdir -p results/estimation
	($(PIN) $(BIN)/python scripts/estimation_study.py --cases cstr electrochem \
		> results/estimation/cstr_electrochem.log 2>&1) & \
	($(PIN1) $(BIN)/python scripts/estimation_study.py --cases fourtank \
		> results/estimation/fourtank.log 2>&1) & \
	wait; $(BIN)/python scripts/estimation_study.py --table-only

# Reliability over randomized batched closed loops (PINN- vs true-model MPC on the same 100
# scenarios per case, nominal plant and parameter mismatch, offset-free on and off;
# results/scenarios_<case>/): the CSTR and the electrode on one core, the four-tank on the
# other (about 20 min, the CSTR and electrode chain; 27 min measured for the three cases one
# after the other on one pinned core)
scenarios: install
	@mkdir -p results
	($(PIN) $(BIN)/python scripts/scenarios_study.py --cases cstr electrochem --no-progress \
		> results/scenarios_cstr_electrochem.log 2>&1) & \
	($(PIN1) $(BIN)/python scripts/scenarios_study.py --cases fourtank --no-progress \
		> results/scenarios_fourtank.log 2>&1) & \
	wait; $(BIN)/python scripts/scenarios_study.py --table-only

# Gradient-based tuning of the MPC weights and filter gain (results/tune_<case>/): the CSTR on
# one core, the four-tank on the other (about 7 min); 32 training and 32 held-out scenarios each
TUNE_SETS := tune.train.n=32 tune.heldout.n=32 hydra.output_subdir=null
tune: install
	@mkdir -p results
	($(PIN) $(BIN)/python -m pinn_jax.tune case=cstr $(TUNE_SETS) \
		hydra.run.dir=results/tune_cstr > results/tune_cstr.log 2>&1) & \
	($(PIN1) $(BIN)/python -m pinn_jax.tune --config-dir $(FOURTANK) case=fourtank \
		tune.params=[alpha,beta,offset_filter] $(TUNE_SETS) \
		hydra.run.dir=results/tune_fourtank > results/tune_fourtank.log 2>&1) & \
	wait; tail -n 30 results/tune_cstr.log results/tune_fourtank.log | grep -v '%|'

# Plant-model mismatch (results/mismatch/): 200 noisy closed-loop samples of a mismatched plant,
# the nominal PINN against a data-driven network, the hybrid PINN with learned parameters and a
# PINN on the true equations; the CSTR on one core, the four-tank on the other
mismatch: install
	@mkdir -p results/mismatch
	($(PIN) $(BIN)/python scripts/mismatch_study.py --cases cstr \
		> results/mismatch/cstr.log 2>&1) & \
	($(PIN1) $(BIN)/python scripts/mismatch_study.py --cases fourtank \
		> results/mismatch/fourtank.log 2>&1) & \
	wait; $(BIN)/python scripts/docs_results

# The hybrid and the true-equations PINN over training seeds 0-4 on make mismatch's data
# (results/mismatch/<case>/seeds.json)
mismatch-seeds: install
	($(PIN) $(BIN)/python scripts/mismatch_study.py --cases cstr --seeds 0 1 2 3 4 \
		> results/mismatch/cstr_seeds.log 2>&1) & \
	($(PIN1) $(BIN)/python scripts/mismatch_study.py --cases fourtank --seeds 0 1 2 3 4 \
		> results/mismatch/fourtank_seeds.log 2>&1) & \
	wait; $(BIN)/python scripts/docs_results

# the controller on the plant network: plant server + guarded PINN-MPC service over OPC UA
# (secured, faults injected) on localhost in accelerated time -> results/plant_demo/
plant-demo: install
	$(BIN)/python scripts/plant_demo.py --case cstr --cycle-s 0.25 --out results/plant_demo

# 20 loops on one plant server, 10 minutes at a 1 s cycle, then 3 with a read request each
# cycle in place of the subscription -> results/opcua/load.json
opcua-load: install
	$(BIN)/python scripts/opcua_load.py --loops 20 --minutes 10 --baseline-minutes 3 --out results/opcua

# The guarded PINN-MPC away from operation (results/stress/): starts across each state box under
# the unguarded and guarded PINN-MPC and the true-model MPC, mid-run disturbances and edge
# setpoints, randomized batched loops with the guard on (64 loops, a tolerance sweep, and 10^6
# steps per case), the bound's coverage; the four-tank's randomized loops and its 10^6 steps
# also with its level limits (limits=fourtank), the disturbances and the CSTR's tolerance
# sweep also with mpc.multistart=always; one run after another (they merge into one record),
# each pinned; hours on one core
stress: install
	@mkdir -p results/stress
	$(PIN) $(BIN)/python scripts/stress_study.py --cases cstr electrochem \
		> results/stress/cstr_electrochem.log 2>&1
	$(PIN1) $(BIN)/python scripts/stress_study.py --cases fourtank --sections starts randomized \
		disturbances tolerance coverage > results/stress/fourtank.log 2>&1
	$(PIN1) $(BIN)/python scripts/stress_study.py --cases fourtank --limits --sections randomized \
		scale > results/stress/fourtank_limits.log 2>&1
	$(PIN) $(BIN)/python scripts/stress_study.py --multistart always --sections disturbances \
		> results/stress/multistart.log 2>&1
	$(PIN) $(BIN)/python scripts/stress_study.py --cases cstr --multistart always --sections \
		tolerance >> results/stress/multistart.log 2>&1
	$(BIN)/python scripts/stress_study.py --table-only

# State limits and the real-time-iteration mode over seeds 0-4, every case (results/mpc_study/)
study: install
	$(PIN) $(BIN)/python scripts/mpc_study.py --out results/mpc_study

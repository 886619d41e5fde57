# anchorsweep: `make sweep` and `make test` are the contract; both create .venv when it is missing.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
SWEEP   ?= sweeps/default.yaml
STUDY   ?= paper_cpu
N       ?= 100
TRIALS  ?= 40
TASK    ?= stack

.PHONY: sweep study test test-fast smoke ui search optuna-ui plan bench bench-sim bench-render bench-train bench-sweep bench-profile bench-learn bench-gpu gpu-smoke lint format clean

# torch==2.13.0 first: on the CPU machines it is a local CPU build, which spares a multi-GB CUDA download.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0 || $(BIN)/pip install -q 'torch>=2.13,<2.15'
	$(BIN)/pip install -q -e '.[dev]' --config-settings editable_mode=compat
	touch $@

sweep: $(STAMP)
	$(BIN)/python -m orchestrator sweep $(SWEEP)

# Every experiment of the paper beside its numbers. The CPU-sized study is the default on every
# machine: the GPU-sized one (STUDY=paper) is hours of GPU time, so it is asked for by name.
study: $(STAMP)
	$(BIN)/python -m orchestrator study studies/$(STUDY).yaml

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

smoke: $(STAMP)
	$(BIN)/python -m orchestrator sweep sweeps/smoke.yaml

ui: $(STAMP)
	$(BIN)/python -m orchestrator ui $(if $(EXPERIMENT),--experiment '$(EXPERIMENT)',) $(if $(PORT),--port $(PORT),)

# On a CPU machine pass BASE=franka_stack_cpu (the default base is sized for a GPU); SET holds
# spec fields fixed, e.g. SET="layout=spread sigma=0.3".
search: $(STAMP)
	$(BIN)/python -m orchestrator search --N $(N) --trials $(TRIALS) --task $(TASK) $(if $(BASE),--base $(BASE),) $(foreach s,$(SET),--set $(s))

optuna-ui: $(STAMP)
	$(BIN)/python -m orchestrator optuna-ui $(if $(PORT),--port $(PORT),)

plan: $(STAMP)
	$(BIN)/python -m orchestrator plan --N $(N) $(if $(FROM),--from $(FROM),) $(if $(REGIME),--regime '$(REGIME)',)

bench-sim: $(STAMP)
	$(BIN)/python -m bench.bench_sim

bench-render: $(STAMP)
	$(BIN)/python -m bench.bench_render

bench-train: $(STAMP)
	$(BIN)/python -m bench.bench_train

bench-sweep: $(STAMP)
	$(BIN)/python -m bench.bench_sweep

bench-profile: $(STAMP)
	$(BIN)/python -m bench.profile_cohort

bench-learn: $(STAMP)
	$(BIN)/python -m bench.bench_learn

bench: bench-sim bench-train bench-sweep

# On a GPU machine where the venv cannot be built (no network: bench/README.md says how to bring
# the wheels), run `bash bench/gpu.sh` directly.
bench-gpu: $(STAMP)
	PY=$(BIN)/python bash bench/gpu.sh

# On one GPU: every row the sweeps ship through the engine with graphs on and off (bench/gpu_smoke.py).
gpu-smoke: $(STAMP)
	$(BIN)/python -m bench.gpu_smoke

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format . && $(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) .pytest_cache

# DexFruit entry points. `make demo` and `make test` each set everything up first.
VENV := .venv
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint bench gpu-check clean

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

## The main job: the shipped learned policy and baselines on simulated strawberries, a
## FruitSplat before/after scan of one handled fruit, and the report page in outputs/demo/.
demo: setup
	$(VENV)/bin/dexfruit reproduce --profile demo --out outputs/demo

## Lint and the full test suite.
test: setup lint
	$(VENV)/bin/pytest

lint: setup
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench

## Benchmarks; they print the figures recorded in BENCHMARKS.md.
bench: setup
	$(VENV)/bin/python bench/env_speed.py
	$(VENV)/bin/python bench/tactile_synthesis.py
	$(VENV)/bin/python bench/data_loading.py
	$(VENV)/bin/python bench/grasp_table.py --out outputs/bench/grasp-table
	$(VENV)/bin/python bench/grasp_table.py --out outputs/bench/expert --controllers expert --fresh 20 --trials 0

## On a machine with a CUDA GPU: the GPU-only tests (skipped elsewhere) and the policy
## inference bench on the GPU. It fails when torch sees no GPU, so a skip is not a pass.
gpu-check: setup
	$(VENV)/bin/python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'error: torch sees no CUDA GPU')"
	$(VENV)/bin/pytest tests/test_policy.py tests/fruitsplat/test_rasterizer.py -k "gpu or cuda"
	$(VENV)/bin/python bench/policy_inference.py --device cuda --repeats 10

clean:
	rm -rf outputs .pytest_cache .ruff_cache

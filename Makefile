# DexFruit entry points. `make demo` and `make test` each set everything up first.
# PYTHON and VENV reach scripts/setup.sh: `PYTHON=python3.12 VENV=.venv-py312 make test`
# builds and tests a Python 3.12 environment beside .venv and leaves .venv alone.
export VENV ?= .venv
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: setup demo test test-py312 lint bench gpu-check lerobot-check clean

$(STAMP): pyproject.toml scripts/setup.sh scripts/find_python.sh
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

## Opt-in, not in CI: a Python 3.12 smoke in its own .venv-py312 (torch and torchvision
## come from PyPI there, a CUDA build of several GB). The whole suite on 3.12:
## `PYTHON=python3.12 VENV=.venv-py312 make test`.
# every module imported (layering), the command line, MuJoCo, zarr + the DataLoader, h5py,
# PyAV + pyarrow + rerun (exchange), torch training and rollout, mujoco-then-torch
PY312_SMOKE := tests/test_layering.py tests/test_cli.py tests/test_env.py tests/test_sampler.py \
	tests/test_hdf5_import.py tests/test_exchange.py tests/test_policy_rollout.py \
	tests/test_render_then_train.py
test-py312:
	$(MAKE) PYTHON=python3.12 VENV=.venv-py312 setup
	.venv-py312/bin/pytest $(PY312_SMOKE)

## LeRobot's own LeRobotDataset loads a fresh export (scripts/lerobot_check.sh); it builds
## .venv-lerobot on Python 3.12 with LeRobot's own torch, several GB.
lerobot-check: setup
	bash scripts/lerobot_check.sh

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

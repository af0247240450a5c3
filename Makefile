# Quick start: `make demo` (the default pipeline on the embedded data) and `make test`.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export HF_HUB_OFFLINE := 1
export HF_DATASETS_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false

# Python 3.12: pyenv's shim (selected by .python-version), else pyenv's install dir, else PATH.
PYTHON312 := $(shell command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys' >/dev/null 2>&1 && echo python3.12 || \
	ls -d $$(pyenv root 2>/dev/null)/versions/3.12*/bin/python3.12 2>/dev/null | tail -n 1)

.PHONY: setup test test-fast demo bench results-cpu benchmark-cpu maskvit-cpu clean-venv system-deps

$(VENV)/.installed: pyproject.toml .ci/constraints.txt
	@if [ -z "$(PYTHON312)" ]; then echo "error: Python 3.12 not found (install it, e.g. 'pyenv install 3.12')" >&2; exit 1; fi
	@$(MAKE) --no-print-directory system-deps
	$(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev,wandb]' -c .ci/constraints.txt  # ranges from pyproject, versions from the tested stack
	@touch $@

setup: $(VENV)/.installed

# Headless MuJoCo rendering uses Mesa's EGL; install it when missing (Debian, root).
system-deps:
	@if ! ldconfig -p | grep -q 'libEGL_mesa.so'; then \
		echo "installing Mesa EGL (libegl1 libegl-mesa0 libgl1-mesa-dri)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libglib2.0-0; \
	fi

# Two pytest-xdist workers (one per core; tests/conftest.py starts the longest tests first and hands
# out a test or two at a time, so both finish together; the 20 longest are listed). TEST_WORKERS=0 runs in one process.
TEST_WORKERS ?= 2
test: setup
	$(PY) -m pytest -q --timeout=1800 -n $(TEST_WORKERS) --dist load --maxschedchunk 2 --durations=20

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

demo: setup
	$(VENV)/bin/stp demo

# The CPU-profile figures of docs/evaluation.md and docs/attention.md (about 1 h on 2 cores):
# tiny STP on the default corpus, demos of the five MetaWorld tasks, BC for it and a random init, report, attention maps.
# They keep the protocol they were measured with (10 demos, 5 episodes, epochs 50 and 100, the five tasks); the
# calibrated cpu profile (configs/suites/metaworld/cpu.yaml) has 50 demos, 10 episodes and four tasks.
RESULTS := runs/results_cpu
RESULTS_PROTOCOL := --set num_demos=10 --set episodes=5 --set bc_eval_every=50 \
	--task assembly --task bin-picking --task button-press-topdown --task drawer-open --task hammer
results-cpu: setup
	$(VENV)/bin/stp pretrain --config pretrain/cpu_stp --run-dir $(RESULTS)/pretrain --resume
	$(VENV)/bin/stp demos --suite metaworld --root $(RESULTS)/demos --workers 2 --episodes 10
	$(VENV)/bin/stp bc --encoder $(RESULTS)/pretrain/checkpoints/step_00000400 --name stp-tiny-corpus \
		--demos $(RESULTS)/demos --suite metaworld --profile cpu --out $(RESULTS)/bc/stp --no-progress $(RESULTS_PROTOCOL)
	$(VENV)/bin/stp bc --encoder random:vit_tiny_patch16 --name random-init \
		--demos $(RESULTS)/demos --suite metaworld --profile cpu --out $(RESULTS)/bc/random --no-progress $(RESULTS_PROTOCOL)
	$(VENV)/bin/stp report $(RESULTS)/bc/stp/results.jsonl $(RESULTS)/bc/random/results.jsonl --baseline random-init --out $(RESULTS)/report
	$(VENV)/bin/stp attention --encoder random:vit_tiny_patch16 --encoder $(RESULTS)/pretrain/checkpoints/step_00000400 \
		--labels random-init stp-tiny-corpus --dataset $(RESULTS)/demos/hammer --frames 0 60 120 180 \
		--encoder-image-size 112 --out $(RESULTS)/attention

# The MaskViT CPU profile end to end: docs/maskvit.md's prediction and planning numbers (the planning
# ladder: oracle CEM -> oracle through the tokenizer -> MaskViT CEM, and random, 20 seeds each); each step
# resumes or skips what its run folder (runs/maskvit_cpu) already has. The docs' numbers are the reduced
# variant `make maskvit-cpu MASKVIT_ARGS="run_dir=/tmp/mv/cpu train.max_steps=800"` (docs/maskvit.md).
MASKVIT_ARGS ?=
maskvit-cpu: setup
	for step in videos tokenizer train predict; do OMP_NUM_THREADS=1 $(VENV)/bin/stp maskvit $$step $(MASKVIT_ARGS) || exit 1; done
	OMP_NUM_THREADS=1 $(VENV)/bin/stp maskvit predict --out predict_shuffled --shuffle-actions $(MASKVIT_ARGS)
	OMP_NUM_THREADS=1 $(VENV)/bin/stp maskvit plan $(MASKVIT_ARGS)

# The whole CPU benchmark (eval/benchmark/, configs/benchmark/cpu.yaml): corpus of three simulators, tiny MAE and
# STP, post-pre-training, frozen BC of six encoders on 15 tasks x 3 seeds, report -> docs/results-cpu.md.
# Resumable: rerunning continues after the last finished stage (runs/benchmark_cpu/stages.jsonl).
# BENCHMARK=benchmark/cpu_reduced runs the reduced variant (one task per suite, ~4.5 h of stages on 2 cores; resumable).
BENCHMARK ?= benchmark/cpu
benchmark-cpu: setup
	$(PY) -m eval.benchmark --config $(BENCHMARK)

bench: setup
	for script in benchmarks/*.py; do $(PY) $$script || exit 1; done

clean-venv:
	rm -rf $(VENV)

# fusionvo — every target builds what it needs from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export WANDB_MODE ?= offline

.PHONY: install train test lint bench study clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first and pinned: a bare or ranged torch would pull a multi-GB CUDA build.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The main job on the embedded default: the synthetic set (generated on first use), fusion=mlf,
# the CPU budget setting; on a GPU: make train ARGS="trainer=gpu" or plain python -m fusionvo.train.
train: $(STAMP)
	$(BIN)/python -m fusionvo.train experiment=synthetic_quick $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/pose_inference.py
	$(BIN)/python benchmarks/train_throughput.py
	$(BIN)/python benchmarks/data_throughput.py
	$(BIN)/python benchmarks/eval_speed.py

study: $(STAMP)
	$(BIN)/python experiments/run_study.py $(ARGS)

clean:
	rm -rf $(VENV) outputs logs .pytest_cache

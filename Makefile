# fusionvo — every target builds what it needs from nothing.
#   make install    .venv with fusionvo[dev,export], editable, at the versions in constraints.txt
#   make train      the main job (experiment=synthetic_quick); ARGS= adds Hydra overrides
#   make test       the whole suite (what CI runs), one pytest-xdist worker per core; ARGS= adds pytest options
#   make test-fast  the unit tests (-m "not slow": no training, subprocesses or multi-net checks), under 3 min
#   make lint       ruff on src, tests and benchmarks
#   make bench      the speed and memory benchmarks in benchmarks/
#   make study      python -m fusionvo.study (conf/study/default.yaml); ARGS= adds its overrides
#   make gpu-wheels the wheels benchmarks/gpu_check.sh installs on the device machine
#   make clean      remove .venv and run outputs
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export WANDB_MODE ?= offline

.PHONY: install train test test-fast lint bench study gpu-wheels clean

# constraints.txt pins every dependency at the versions the recorded figures were made with.
$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first and pinned: a bare or ranged torch would pull a multi-GB CUDA build.
	$(BIN)/pip install -c constraints.txt torch==2.13.0
	$(BIN)/pip install -c constraints.txt -e '.[dev,export]'
	touch $(STAMP)

install: $(STAMP)

# The main job on the embedded default: the synthetic set (generated on first use), fusion=mlf,
# the CPU budget setting; on a GPU: make train ARGS="trainer=gpu" or plain python -m fusionvo.train.
train: $(STAMP)
	$(BIN)/python -m fusionvo.train experiment=synthetic_quick $(ARGS)

# --dist loadgroup keeps the tests of a shared costly fixture on one worker (tests/conftest.py); ARGS="-n 0" runs serially.
test: $(STAMP)
	$(BIN)/python -m pytest -n auto --dist loadgroup $(ARGS)

# The slow marks are set in tests/conftest.py (pytest_collection_modifyitems).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/pose_inference.py
	$(BIN)/python benchmarks/pose_nets.py
	$(BIN)/python benchmarks/train_throughput.py
	$(BIN)/python benchmarks/data_throughput.py
	$(BIN)/python benchmarks/eval_speed.py

study: $(STAMP)
	$(BIN)/python -m fusionvo.study $(ARGS)

# Wheels for benchmarks/gpu_check.sh on the device machine (Python 3.12, no network there): what its
# image lacks, at the versions installed here. antlr4 4.9.3 is only an sdist on PyPI: built here.
GPU_WHEELS := hydra-core omegaconf kornia kornia_rs
gpu-wheels: $(STAMP)
	mkdir -p .whl
	grep -qxF '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
	$(BIN)/pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
	  --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d .whl \
	  $$(for p in $(GPU_WHEELS); do echo "$$p==$$($(BIN)/python -c "import importlib.metadata as m; print(m.version('$$p'))")"; done)
	$(BIN)/pip wheel -q --no-deps -w .whl "antlr4-python3-runtime==$$($(BIN)/python -c "import importlib.metadata as m; print(m.version('antlr4-python3-runtime'))")"
	ls .whl

clean:
	rm -rf $(VENV) outputs logs .pytest_cache

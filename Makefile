# Two entry points: `make demo` (the main job) and `make test`. Each sets itself up.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The versions the project is tested on (a fresh install would take the newest in the
# pyproject ranges); `pip install -e .` without it still works.
CONSTRAINTS := constraints.txt
ARGS ?=

.PHONY: setup demo test test-slow test-browser lint bench train-recipe

$(STAMP): pyproject.toml $(CONSTRAINTS)
	@if [ "$$(id -u)" = "0" ] && ! ldconfig -p | grep -q libusb-1.0; then \
		echo "installing libusb-1.0-0 (open3d needs it)"; \
		(apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || \
		 (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libusb-1.0-0 >/dev/null)); fi
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	@# the CPU wheel of torch 2.13.0 (on this machine's disk); a bare range would pull a 7 GB CUDA build
	$(BIN)/python -c 'import torch' 2>/dev/null || $(BIN)/python -m pip install -q -c $(CONSTRAINTS) 'torch==2.13.0'
	@# the ONNX runtimes too, so the tests of the fast-inference backends run (not skip)
	$(BIN)/python -m pip install -q -c $(CONSTRAINTS) -e '.[test,onnx,openvino]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/svs demo $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow || [ $$? -eq 5 ]  # 5: none collected

test-browser: $(STAMP)
	@if [ "$$(id -u)" = "0" ] && ! command -v chromium >/dev/null; then \
		(apt-get install -y -qq chromium >/dev/null 2>&1 || \
		 (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq chromium >/dev/null)); fi
	$(BIN)/python -m pytest -q -m browser || [ $$? -eq 5 ]

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_ops.py
	$(BIN)/python benchmarks/bench_models.py

train-recipe: $(STAMP)
	$(BIN)/svs train recipe --preset tiny --out runs/recipe

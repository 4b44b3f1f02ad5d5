# One entry point for setting up, building, testing and running the insertion stack.
#
#   make train   set everything up, then run the main job (learner train on the embedded simulator)
#   make test    set everything up, then run fmt, clippy and the whole test suite
#
# Everything heavy is cached outside the checkout, so a fresh clone reuses it:
#   $(CACHE)/torch-venv   PyTorch 2.13.0 from PyPI (libtorch for tch 0.26), verified by version
#   $(CACHE)/target       cargo's target directory
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c

CACHE ?= $(or $(XDG_CACHE_HOME),$(HOME)/.cache)/adaptive-insertion
TORCH_VERSION := 2.13.0
VENV := $(CACHE)/torch-venv
PYTHON ?= python3

export CARGO_TARGET_DIR ?= $(CACHE)/target
export LIBTORCH_USE_PYTORCH := 1
# torch-sys runs `python` when VIRTUAL_ENV is set: the venv's interpreter finds the venv's torch.
export VIRTUAL_ENV := $(VENV)
export PATH := $(VENV)/bin:$(PATH)

CARGO ?= cargo
RUN_ARGS ?=

.PHONY: setup setup-system setup-torch train test build release fmt clippy unit env clean-cache

## setup: system packages the build needs (if missing), and PyTorch in the cached venv
setup: setup-system setup-torch

# plotters' ttf backend links fontconfig/freetype and draws text with DejaVu.
setup-system:
	@if pkg-config --exists fontconfig freetype2 2>/dev/null && [ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]; then \
	  echo "setup: fontconfig, freetype and DejaVu fonts present"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "setup: installing libfontconfig1-dev libfreetype-dev fonts-dejavu-core pkg-config"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libfontconfig1-dev libfreetype-dev fonts-dejavu-core pkg-config; \
	else \
	  echo "setup: please install libfontconfig1-dev libfreetype-dev fonts-dejavu-core pkg-config (sudo apt-get install ...)"; exit 1; \
	fi

setup-torch:
	@if "$(VENV)/bin/python" -W ignore -c "import sys, torch; sys.exit(0 if torch.__version__.split('+')[0] == '$(TORCH_VERSION)' else 1)" 2>/dev/null; then \
	  echo "setup: PyTorch $(TORCH_VERSION) present in $(VENV)"; \
	else \
	  echo "setup: installing torch==$(TORCH_VERSION) into $(VENV) (about 70 s, 4.7 GB)"; \
	  rm -rf "$(VENV)"; mkdir -p "$(CACHE)"; \
	  $(PYTHON) -m venv "$(VENV)"; \
	  "$(VENV)/bin/pip" install --disable-pip-version-check --quiet "torch==$(TORCH_VERSION)"; \
	  "$(VENV)/bin/python" -W ignore -c "import torch; assert torch.__version__.split('+')[0] == '$(TORCH_VERSION)', torch.__version__"; \
	fi
	@# ur_rtde (UR's de-facto client library) is the real peer the emulator tests talk to.
	@"$(VENV)/bin/python" -c "import rtde_control, rtde_receive, dashboard_client" 2>/dev/null || \
	  { echo "setup: installing ur-rtde==1.6.5 into $(VENV)"; "$(VENV)/bin/pip" install --disable-pip-version-check --quiet "ur-rtde==1.6.5"; }

## env: print the environment the other targets use (eval "$(make -s env)" to build by hand)
env:
	@echo "export CARGO_TARGET_DIR='$(CARGO_TARGET_DIR)'"
	@echo "export LIBTORCH_USE_PYTORCH=1"
	@echo "export VIRTUAL_ENV='$(VENV)'"
	@echo "export PATH='$(VENV)/bin':\"\$$PATH\""

build: setup
	$(CARGO) build --workspace --all-targets

release: setup
	$(CARGO) build --workspace --release

## train: the main job
train: setup
	$(CARGO) run --release -p learner -- train $(RUN_ARGS)

fmt:
	$(CARGO) fmt --all -- --check

clippy: setup
	$(CARGO) clippy --workspace --all-targets -- -D warnings

unit: setup
	$(CARGO) test --workspace

## test: everything CI checks
test: setup fmt clippy unit

clean-cache:
	rm -rf "$(CACHE)"

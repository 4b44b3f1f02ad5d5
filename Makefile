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

.PHONY: setup setup-system setup-chromium setup-torch train test build release fmt clippy unit env clean-cache

## setup: system packages the build needs (if missing), and PyTorch in the cached venv
setup: setup-system setup-chromium setup-torch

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

# The web page test of `learner serve` (learner/tests/serve_web.rs) loads it in headless Chromium.
setup-chromium:
	@if command -v chromium >/dev/null 2>&1; then \
	  echo "setup: chromium present"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "setup: installing chromium"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	else \
	  echo "setup: please install chromium (sudo apt-get install chromium)"; exit 1; \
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

.PHONY: setup-deploy-tools install install-build bench
setup: setup-deploy-tools

# patchelf points the installed learner at its bundled libtorch; systemd-analyze checks the units.
setup-deploy-tools:
	@missing=""; \
	command -v patchelf >/dev/null || missing="$$missing patchelf"; \
	command -v systemd-analyze >/dev/null || missing="$$missing systemd"; \
	if [ -z "$$missing" ]; then \
	  echo "setup: patchelf and systemd-analyze present"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "setup: installing$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	else \
	  echo "setup: please install$$missing (sudo apt-get install$$missing)"; exit 1; \
	fi

## install: binaries, configs, systemd units and docs (docs/deployment.md)
#
#   make install [PREFIX=/usr/local] [DESTDIR=]   builds the release binaries first
#   make install INSTALL_BUILD=0                  installs what is already built (e.g. under sudo)
#
# Under the system prefixes /usr and /usr/local, configs go to /etc/adaptive-insertion and units
# to /etc/systemd/system, where operators and systemd look; any other prefix is self-contained
# ($(PREFIX)/etc/adaptive-insertion, $(PREFIX)/lib/systemd/system). Each directory can be set.
#
# libtorch: the build links the venv's copy through an rpath; an installed learner must not
# depend on a build tree, so the libraries it loads from outside the system's lib directories
# (ldd: libtorch and its companions from the venv, or from LIBTORCH) are copied to LIBDIR and
# its rpath is rewritten to $ORIGIN/<BINDIR to LIBDIR>, which also resolves inside DESTDIR.
# Configs: a file the operator edited (it differs from the copy shipped last time, kept under
# DATADIR/configs) stays, and the new shipped one lands beside it as <name>.dist; an unedited
# file is updated.
# The tools look for tasks, demos and default configs under configs/ of their working directory
# (the units' WorkingDirectory), hence the link SYSCONFDIR/configs -> SYSCONFDIR.
# Units: ExecStart, config and doc paths are rewritten to the chosen directories.
PREFIX ?= /usr/local
DESTDIR ?=
ifneq ($(filter /usr /usr/local,$(patsubst %/,%,$(PREFIX))),)
SYSCONFDIR ?= /etc/adaptive-insertion
UNITDIR ?= /etc/systemd/system
else
SYSCONFDIR ?= $(PREFIX)/etc/adaptive-insertion
UNITDIR ?= $(PREFIX)/lib/systemd/system
endif
BINDIR ?= $(PREFIX)/bin
LIBDIR ?= $(PREFIX)/lib/adaptive-insertion
DOCDIR ?= $(PREFIX)/share/doc/adaptive-insertion
DATADIR ?= $(PREFIX)/share/adaptive-insertion
INSTALL_BUILD ?= 1
# dev installs the debug build (the install test uses it: `cargo test` has already built it).
INSTALL_PROFILE ?= release
INSTALL_BINS := controller-rt learner sim sim-bench ur-emulator
INSTALL_FROM = $(CARGO_TARGET_DIR)/$(if $(filter dev,$(INSTALL_PROFILE)),debug,$(INSTALL_PROFILE))

# Only what the build needs from setup: a cell's PC needs none of the test tools.
install-build: setup-system setup-torch setup-deploy-tools
	$(CARGO) build --profile $(INSTALL_PROFILE) -p controller-rt -p learner -p sim --bins

install: $(if $(filter 0,$(INSTALL_BUILD)),setup-deploy-tools,install-build)
	@d="$(DESTDIR)"; from="$(INSTALL_FROM)"; \
	for b in $(INSTALL_BINS); do \
	  [ -x "$$from/$$b" ] || { echo "install: $$from/$$b is not built (drop INSTALL_BUILD=0)"; exit 1; }; \
	done; \
	install -d "$$d$(BINDIR)" "$$d$(LIBDIR)" "$$d$(SYSCONFDIR)" "$$d$(UNITDIR)" "$$d$(DOCDIR)"; \
	for b in $(INSTALL_BINS); do install -m 755 "$$from/$$b" "$$d$(BINDIR)/$$b"; done; \
	echo "install: $(INSTALL_BINS) -> $$d$(BINDIR)"; \
	libs=$$(env -u LD_LIBRARY_PATH ldd "$$from/learner" | awk '$$3 ~ /^\// && $$3 !~ /^\/(usr\/)?lib(32|64)?\// { print $$3 }'); \
	grep -q '/libtorch_cpu\.so$$' <<<"$$libs" || \
	  { echo "install: ldd $$from/learner does not resolve libtorch_cpu.so (through its rpath)"; exit 1; }; \
	for l in $$libs; do install -m 644 "$$l" "$$d$(LIBDIR)/$$(basename "$$l")"; done; \
	rel=$$(realpath -m --relative-to="$(BINDIR)" "$(LIBDIR)"); \
	patchelf --set-rpath "\$$ORIGIN/$$rel" "$$d$(BINDIR)/learner"; \
	echo "install: libtorch ($$(echo $$libs | wc -w) libraries) -> $$d$(LIBDIR); learner rpath \$$ORIGIN/$$rel"; \
	etc="$$d$(SYSCONFDIR)"; shipped="$$d$(DATADIR)/configs"; \
	for f in configs/*.toml $$(find configs/tasks configs/demos configs/urscript configs/experiments -type f 2>/dev/null | sort); do \
	  rel="$${f#configs/}"; dst="$$etc/$$rel"; install -d "$$(dirname "$$dst")" "$$(dirname "$$shipped/$$rel")"; \
	  if [ -e "$$dst" ] && ! cmp -s "$$f" "$$dst" && ! cmp -s "$$dst" "$$shipped/$$rel"; then \
	    install -m 644 "$$f" "$$dst.dist"; echo "install: kept the edited $$dst; the shipped version is $$dst.dist"; \
	  else install -m 644 "$$f" "$$dst"; fi; \
	  install -m 644 "$$f" "$$shipped/$$rel"; \
	done; \
	ln -sfn . "$$etc/configs"; \
	echo "install: configs -> $$etc"; \
	for u in configs/systemd/*.service; do \
	  dst="$$d$(UNITDIR)/$$(basename "$$u")"; \
	  sed -e 's|/usr/local/share/doc/adaptive-insertion|$(DOCDIR)|g' \
	      -e 's|/usr/local/bin/|$(BINDIR)/|g' \
	      -e 's|/etc/adaptive-insertion|$(SYSCONFDIR)|g' "$$u" > "$$dst.tmp"; \
	  chmod 644 "$$dst.tmp"; mv "$$dst.tmp" "$$dst"; \
	  echo "install: unit $$dst"; \
	done; \
	install -m 644 README.md docs/*.md "$$d$(DOCDIR)/"; \
	echo "install: docs -> $$d$(DOCDIR)"; \
	if [ -z "$$d" ]; then echo "install: done; now systemctl daemon-reload (docs/deployment.md)"; fi

## bench: every benchmark of the project -> docs/BENCHMARKS.md (tests/bench/bench.py)
#
#   make bench                 the full suite, including one 40,000-step A2 training run
#   make bench BENCH_QUICK=1   shortened runs and no training run: a smoke check of the suite
SB3_VERSION := 2.9.2
BENCH_QUICK ?=
bench: setup-system setup-torch
	@"$(VENV)/bin/python" -W ignore -c "import sys, stable_baselines3 as s; sys.exit(s.__version__ != '$(SB3_VERSION)')" 2>/dev/null || \
	  { echo "bench: installing stable-baselines3==$(SB3_VERSION) into $(VENV) (the SAC peer)"; \
	    "$(VENV)/bin/pip" install --disable-pip-version-check --quiet "stable-baselines3==$(SB3_VERSION)"; }
	$(CARGO) build --release -p controller-rt -p learner -p sim --bins
	$(CARGO) build --release -p controller-rt --examples
	BENCH_QUICK="$(BENCH_QUICK)" "$(VENV)/bin/python" tests/bench/bench.py

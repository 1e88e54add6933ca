# SPDX-License-Identifier: GPL-3.0-or-later
# make setup: install what is missing (Debian packages, .venv, the package), idempotent and fast.
# make demo:  the quick consistency study.     make test: every test, C++ and Python.

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
PYTHON ?= python3
APT_PACKAGES := g++ make cmake ninja-build libcgal-dev libeigen3-dev libgmp-dev libmpfr-dev libgtest-dev \
                python3 python3-dev python3-venv
PY_BUILD_DEPS := "scikit-build-core>=0.10" "nanobind>=2.0"
SOURCES := $(shell find src include tests/cpp examples -type f) CMakeLists.txt pyproject.toml
OUT ?= out

.PHONY: setup system demo test test-cpp test-python bench clean

setup: system $(VENV)/.installed

# debian packages: installed with apt-get when root, otherwise the exact command is printed
system:
	@missing=$$(for p in $(APT_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian packages:" $$missing; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	  else \
	    echo "missing Debian packages; run:"; echo "  sudo apt-get install -y $$missing"; exit 1; \
	  fi; \
	fi

$(VENV)/.deps: pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PY) -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print('\n'.join(p['dependencies'] + p['optional-dependencies']['test']))" > $(VENV)/requirements.txt
	$(PIP) install -q $(PY_BUILD_DEPS) -r $(VENV)/requirements.txt
	@touch $@

# one build directory (build/) for the Python module and the C++ tests
$(VENV)/.installed: $(VENV)/.deps $(SOURCES)
	$(PIP) install -q --no-build-isolation -e .
	@touch $@

demo: setup
	$(VENV)/bin/viscera study consistency --quick --out $(OUT)/consistency
	@echo "figures and tables: $(OUT)/consistency/ (consistency.md, fig1_block.png, fig2_stiffness.png, fig3_damping.png)"

test: test-cpp test-python

test-cpp: setup
	ctest --test-dir build --output-on-failure -j2

test-python: setup
	$(PY) -m pytest -q

bench: setup
	$(VENV)/bin/viscera bench step --json $(OUT)/bench_step.json

clean:
	rm -rf build $(OUT) $(VENV)/.installed

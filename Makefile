# SPDX-License-Identifier: GPL-3.0-or-later
# make setup: install what is missing (Debian packages, .venv, the package), idempotent and fast.
# make demo:  the organ scenario, three models compared (about 2 min).   make study: the quick consistency study.
# make test: every test, C++ and Python.
# make test-asan: every test under AddressSanitizer + UndefinedBehaviorSanitizer (build-asan/).
# make test-tsan: the threading tests under ThreadSanitizer (build-tsan/).
# make fuzz:      the fuzz targets for FUZZ_SECONDS each (default 600; make test runs them for 30).

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
PYTHON ?= python3
APT_PACKAGES := g++ make cmake ninja-build libcgal-dev libeigen3-dev libgmp-dev libmpfr-dev libgtest-dev \
                python3 python3-dev python3-venv clang libclang-rt-dev
PY_BUILD_DEPS := "scikit-build-core>=0.10" "nanobind>=2.0"
SOURCES := $(shell find src include tests/cpp examples -type f) CMakeLists.txt pyproject.toml
OUT ?= out

.PHONY: setup system demo study test test-cpp test-python test-fuzz test-asan test-tsan fuzz bench clean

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
	$(VENV)/bin/viscera scenario organ --compare --seconds 0.5 --h-min 0.009 --out $(OUT)/organ
	@echo "figures and numbers: $(OUT)/organ/ (compare.json, forces.png; low/, high/, multires/: summary.json, phases.png, frame_*.png, frame_*.vtu)"

study: setup
	$(VENV)/bin/viscera study consistency --quick --out $(OUT)/consistency
	@echo "figures and tables: $(OUT)/consistency/ (consistency.md, fig1_block.png, fig2_stiffness.png, fig3_damping.png)"

test: test-cpp test-python test-fuzz

test-cpp: setup
	ctest --test-dir build --output-on-failure -j2

# pytest runs on PYTEST_JOBS workers (pytest-xdist), as ctest and the builds use -j2; a worker that a
# crash or a sanitizer ends is named with the test it was running, and the others go on.
PYTEST_JOBS ?= 2
test-python: setup
	$(PY) -m pytest -q -n $(PYTEST_JOBS) --durations=10

# --- sanitizers: every target (core, mesh, tests, the Python module) built with VISCERA_SANITIZE (UBSan
# left out of the three files that are mostly CGAL templates: see CMakeLists.txt) in
# a build folder of its own, at -O1 with line tables (-g1) and asserts (faster overall than -O0: same build
# time, tests about 1.4x faster). The Python tests run the sanitized module in the uninstrumented
# python with the runtime (linked dynamically) preloaded; tests/sanitizers/stage-python gives them a
# venv of their own (BUILD/venv), since the editable install of .venv always imports the plain module,
# and which_viscera.py prints and checks which module they import. pytest captures only at the
# Python level (--capture=sys) so that a sanitizer report, written to fd 2 by a process that then
# exits, is printed rather than lost with pytest's capture file; -v and PYTHONUNBUFFERED name the test
# that was running (a sanitizer ends its xdist worker: pytest names the test the worker was running).
SAN_CMAKE := cmake -S . -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g1" \
             -DPython_EXECUTABLE=$(CURDIR)/$(PY)
SAN_PYTEST := -m pytest -p no:cacheprovider --capture=sys --durations=15 -n $(PYTEST_JOBS)
UBSAN_ENV := UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
# C++ tests: leaks are findings. Python: CPython and numpy keep memory to the end by design, so no
# leak check there; PYTHONMALLOC=malloc sends Python's objects through ASan's malloc too (overflows
# into them are found). libstdc++ is preloaded too: ASan looks up the real __cxa_throw at start-up and
# otherwise aborts at the first C++ exception ("CHECK failed: ... real___cxa_throw").
ASAN_CPP_ENV := ASAN_OPTIONS=halt_on_error=1:detect_leaks=1:detect_stack_use_after_return=1 $(UBSAN_ENV)
ASAN_PY_ENV := LD_PRELOAD="$(shell g++ -print-file-name=libasan.so) $(shell g++ -print-file-name=libstdc++.so)" \
               ASAN_OPTIONS=halt_on_error=1:detect_leaks=0 $(UBSAN_ENV) PYTHONMALLOC=malloc PYTHONUNBUFFERED=1 \
               VISCERA_SANITIZED=address
# threading tests, by name: C++ (gtest names, ctest -R) and Python (pytest -k, names and markers)
TSAN_CTEST_REGEX := Concurrency|Thread|Stress|RelaxVertices
TSAN_PYTEST_K := thread or concurrent or stress
TSAN_ENV := TSAN_OPTIONS=halt_on_error=1:second_deadlock_stack=1
TSAN_PY_ENV := LD_PRELOAD="$(shell g++ -print-file-name=libtsan.so)" $(TSAN_ENV) PYTHONMALLOC=malloc PYTHONUNBUFFERED=1

test-asan: system $(VENV)/.deps
	@mkdir -p build-asan && echo '*' > build-asan/.gitignore
	$(SAN_CMAKE) -B build-asan -DVISCERA_SANITIZE=address,undefined
	cmake --build build-asan -j2
	$(ASAN_CPP_ENV) ctest --test-dir build-asan --output-on-failure -j2
	tests/sanitizers/stage-python build-asan $(PY)
	$(ASAN_PY_ENV) build-asan/venv/bin/python tests/sanitizers/which_viscera.py build-asan
	$(ASAN_PY_ENV) build-asan/venv/bin/python $(SAN_PYTEST) -v

test-tsan: system $(VENV)/.deps
	@mkdir -p build-tsan && echo '*' > build-tsan/.gitignore
	$(SAN_CMAKE) -B build-tsan -DVISCERA_SANITIZE=thread
	cmake --build build-tsan -j2 --target viscera_tests _viscera
	$(TSAN_ENV) ctest --test-dir build-tsan --output-on-failure -j2 --no-tests=error -R '$(TSAN_CTEST_REGEX)'
	tests/sanitizers/stage-python build-tsan $(PY)
	$(TSAN_PY_ENV) build-tsan/venv/bin/python tests/sanitizers/which_viscera.py build-tsan
	$(TSAN_PY_ENV) build-tsan/venv/bin/python $(SAN_PYTEST) -v -k '$(TSAN_PYTEST_K)'

# --- fuzzing: libFuzzer (clang) on the C++ entry points that take meshes, options and transfers
# (fuzz/model_fuzzer.cpp, build-fuzz/), atheris on the mesh readers (fuzz/fuzz_read_mesh.py). Each
# starts from its seed corpus in fuzz/corpus/ and writes what it finds into a scratch folder
# (build-fuzz/corpus-*), never into the repository; a crash leaves its input in build-fuzz/.
FUZZ_SECONDS ?= 600
fuzz: setup
	@mkdir -p build-fuzz/corpus-model build-fuzz/corpus-multires build-fuzz/corpus-read_mesh && echo '*' > build-fuzz/.gitignore
	CXX=clang++ cmake -S . -B build-fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g1" \
	  -DVISCERA_FUZZ=ON -DVISCERA_TESTS=OFF -DVISCERA_PYTHON=OFF > /dev/null
	cmake --build build-fuzz --target viscera_model_fuzzer viscera_multires_fuzzer -j2
	cd build-fuzz && ./viscera_model_fuzzer corpus-model ../fuzz/corpus/model -max_total_time=$(FUZZ_SECONDS) \
	  -timeout=10 -rss_limit_mb=4096 -print_final_stats=1 2>&1 | grep -E 'stat::number_of_executed_units|stat::new_units|Done|ERROR|finding|runtime error|SUMMARY' ; \
	  exit $${PIPESTATUS[0]}
	cd build-fuzz && ./viscera_multires_fuzzer corpus-multires ../fuzz/corpus/multires -max_total_time=$(FUZZ_SECONDS) \
	  -timeout=20 -rss_limit_mb=4096 -print_final_stats=1 2>&1 | grep -E 'stat::number_of_executed_units|stat::new_units|Done|ERROR|finding|runtime error|SUMMARY' ; \
	  exit $${PIPESTATUS[0]}
	cd build-fuzz && ../$(PY) ../fuzz/fuzz_read_mesh.py corpus-read_mesh ../fuzz/corpus/read_mesh \
	  -max_total_time=$(FUZZ_SECONDS) -timeout=10 -print_final_stats=1 2>&1 | grep -E 'stat::number_of_executed_units|stat::new_units|Done|ERROR|finding|Traceback|Error' ; \
	  exit $${PIPESTATUS[0]}

test-fuzz:
	$(MAKE) fuzz FUZZ_SECONDS=30

bench: setup
	$(VENV)/bin/viscera bench step --json $(OUT)/bench_step.json

clean:
	rm -rf build build-asan build-tsan build-fuzz $(OUT) $(VENV)/.installed

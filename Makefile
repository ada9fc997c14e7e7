# nanoscan: the two commands a new user needs are `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
OUT    ?= out/paper
# Small matrices: one BLAS thread is faster, and spinning threads stall a busy 2-core machine.
OPENBLAS_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS

# The versions a commit is tested with: make install and CI install with -c $(CONSTRAINTS).
CONSTRAINTS ?= constraints.txt
QUICK := not slow and not browser
comma := ,

.PHONY: run test test-all test-c test-py test-slow test-sanitize test-browser test-latest test-oldest fuzz fuzz-c mutants docs-figures wheel bench bench-rt rt install clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -c $(CONSTRAINTS) "scikit-build-core>=0.10"

# Install the package (non-editable: the tests run against what a user gets).
install: $(PY)
	$(PIP) install --quiet --no-build-isolation -c $(CONSTRAINTS) ".[test]"

run: install
	$(VENV)/bin/nanoscan reproduce --out $(OUT)

test-c:
	cmake -S . -B build/ctest -DNS_BUILD_TESTS=ON -DCMAKE_BUILD_TYPE=Debug >/dev/null
	cmake --build build/ctest -j 2
	cd build/ctest && ctest --output-on-failure

test-sanitize:
	cmake -S . -B build/csan -DNS_BUILD_TESTS=ON -DNS_SANITIZE=ON -DCMAKE_BUILD_TYPE=Debug >/dev/null
	cmake --build build/csan -j 2
	cd build/csan && ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 ctest --output-on-failure

# The quick suite (<= 2 min on 2 cores): everything but the slow and browser tests.
test-py: install
	$(PY) -m pytest -q -m "$(QUICK)"

test: test-c test-py

# The whole-pipeline and other long tests.
test-slow: install
	$(PY) -m pytest -q -m "slow and not browser"

test-browser: install
	$(PY) -m pytest -q -m browser

# Everything: what CI runs (.ci/run).
test-all: test test-slow test-browser

# The quick suite in a venv of its own (never .venv): $(1) the venv, $(2) pip's version options,
# $(3) the extras. Wheels only (a dependency's sdist would need its own build tools); the package
# itself is built in build/$(1), so these builds share no directory with make install's.
define quick_suite_in
	test -x $(1)/bin/python || $(PYTHON) -m venv $(1)
	$(1)/bin/python -m pip install --quiet --upgrade pip "scikit-build-core>=0.10"
	$(1)/bin/python -m pip install --quiet --only-binary=:all: --no-build-isolation --config-settings=build-dir=build/$(1) $(2) ".[$(3)]"
	@$(1)/bin/python -c "import importlib.metadata as m; print('$(1):', ', '.join(p + ' ' + m.version(p) for p in ('numpy', 'scipy', 'control', 'matplotlib', 'distributed', 'pyarrow', 'threadpoolctl', 'pytest', 'hypothesis')))"
	$(1)/bin/python -m pytest -q -p no:cacheprovider -m "$(QUICK)"
endef

# The quick suite on the newest releases, no constraints: the next numpy or scipy is caught at once.
test-latest:
	$(call quick_suite_in,.venv-latest,--upgrade --upgrade-strategy eager,test$(comma)slycot)

# The quick suite on the oldest versions pyproject.toml claims (constraints-oldest.txt).
test-oldest:
	$(call quick_suite_in,.venv-oldest,-c constraints-oldest.txt,test$(comma)slycot)

# Coverage-guided fuzzing (atheris) of the C core through _core and of the readers. The seed
# corpora in fuzz/corpus/ are read; what the fuzzer finds goes to build/fuzz-* (libFuzzer writes
# into the first directory). FUZZ_SECONDS per harness.
FUZZ_SECONDS ?= 60
fuzz: install
	$(PIP) install --quiet "atheris>=2.3"
	mkdir -p build/fuzz-core build/fuzz-readers
	$(PY) fuzz/fuzz_core.py build/fuzz-core fuzz/corpus/core -max_total_time=$(FUZZ_SECONDS)
	$(PY) fuzz/fuzz_readers.py build/fuzz-readers fuzz/corpus/readers -max_total_time=$(FUZZ_SECONDS)
	scripts/fuzz_c.sh $(FUZZ_SECONDS)

# libFuzzer on the C core itself (Debian's clang; ASan + UBSan); findings go to build/fuzz-c/.
fuzz-c:
	scripts/fuzz_c.sh $(FUZZ_SECONDS)

# The mutations of docs/testing.md, each on a temporary copy of src/ with its catching tests.
mutants: install
	$(PY) scripts/mutants.py

# Regenerate the figure tables in docs/ from runs (tests/test_docs_figures.py checks them).
docs-figures: install
	$(PY) scripts/docs_figures.py

# A manylinux wheel from a clean tree (git archive HEAD), installed and run with no compiler on PATH.
wheel:
	bash scripts/build_wheel.sh dist

bench: install
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# The reference real-time loop (csrc/rt) with a generated controller and the simulated stage.
CONTROLLER ?= out/paper/controller.json
rt: install
	$(VENV)/bin/nanoscan export-c $(CONTROLLER) --out build/rt-gen --prefix ns_ctrl --float32 --sim-stage
	cmake -S . -B build/rt -DNS_BUILD_RT=ON -DNS_RT_GEN_DIR=$(CURDIR)/build/rt-gen -DNS_RT_PREFIX=ns_ctrl >/dev/null
	cmake --build build/rt --target ns_rt_loop

bench-rt: rt
	build/rt/csrc/rt/ns_rt_loop --seconds 10

clean:
	rm -rf build dist out *.egg-info

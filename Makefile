# dea-ic experiment graph: specs/*.yaml in, results/<spec>/ out.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= results
SPEC   ?= specs/fig8a.yaml
JOBS   ?= $(shell nproc 2>/dev/null || echo 2)

.PHONY: help setup lock demo test test-fast lint bench all docs clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 11

# Everything is installed from lock/ (exact versions, every file's hash checked): lock/uv.txt holds the
# installer, lock/requirements.txt the runtime, test, lint and build packages for every supported
# Python.  `make lock` re-resolves both to the newest versions pyproject.toml's ranges allow.
UV_VERSION := 0.13.15
UV_ENV := .uv
UV     := $(UV_ENV)/bin/uv
export UV_PYTHON_DOWNLOADS := never

$(UV): lock/uv.txt
	rm -rf $(UV_ENV)
	$(PYTHON) -m venv $(UV_ENV)
	$(UV_ENV)/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --require-hashes -r lock/uv.txt
	touch $(UV)

$(STAMP): lock/requirements.txt pyproject.toml $(UV)
	test -x $(BIN)/python || $(UV) venv --quiet --python $(PYTHON) $(VENV)
	$(UV) pip sync --quiet --python $(BIN)/python --require-hashes --compile-bytecode lock/requirements.txt
	$(UV) pip install --quiet --python $(BIN)/python --no-deps --no-build-isolation -e .
	touch $(STAMP)

lock: $(UV)  ## re-resolve lock/ to the newest versions pyproject.toml allows (UV_VERSION pins the installer)
	echo "uv==$(UV_VERSION)" | $(UV) pip compile - --quiet --universal --generate-hashes --upgrade \
	  --custom-compile-command "make lock" -o lock/uv.txt
	$(UV) pip compile pyproject.toml --quiet --group build --all-extras --universal --generate-hashes --upgrade \
	  --custom-compile-command "make lock" -o lock/requirements.txt

setup: $(STAMP)  ## create .venv and install dea-ic with its test and lint tools

demo: $(STAMP)  ## design, simulate and report the default spec (SPEC=specs/fig8a.yaml)
	$(BIN)/dea-ic design $(SPEC) --out $(OUT)
	$(BIN)/dea-ic simulate --out $(OUT)
	$(BIN)/dea-ic report --out $(OUT)

# The suite on every core, one test module per worker at a time (its module fixtures are built once).
# Every test that starts a Python process pays for its imports: the installed packages are compiled
# to bytecode at install (--compile-bytecode above) and the package's own modules here, so that
# no process compiles them from source (where PYTHONDONTWRITEBYTECODE is set, none would be cached).
PYTEST := $(BIN)/python -m pytest -q -n $(JOBS) --dist loadscope --durations=10
COMPILE := $(BIN)/python -m compileall -q dea_ic_cli

test: $(STAMP)  ## run the whole test suite (what CI runs)
	@$(COMPILE)
	$(PYTEST)

test-fast: $(STAMP)  ## the inner loop: every test not marked slow
	@$(COMPILE)
	$(PYTEST) -m "not slow"

lint: $(STAMP)  ## ruff on the package and tests, mypy on the core (model, design, sim, sensing)
	$(BIN)/ruff check dea_ic_cli tests docs benchmarks
	$(BIN)/mypy

bench: $(STAMP)  ## design, simulation, verification and study benchmarks -> benchmarks/out/
	$(BIN)/python benchmarks/bench_design.py
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_before_after.py
	$(BIN)/python benchmarks/bench_verify.py
	$(BIN)/python benchmarks/auto_domain.py
	$(BIN)/python benchmarks/bench_studies.py

all: $(STAMP)  ## design -> simulate -> report every spec in specs/ (skips up-to-date results)
	$(BIN)/dea-ic batch specs --out $(OUT) --jobs $(JOBS)

docs: $(STAMP)  ## regenerate the tables of docs/spec.md and docs/hdf5.md from the dataclasses
	$(BIN)/python docs/build_spec_doc.py
	$(BIN)/python docs/build_hdf5_doc.py

clean:  ## remove generated results, benchmark outputs and the compiled-kernel caches (not the venv)
	rm -rf $(OUT) benchmarks/out
	test ! -x $(BIN)/python || $(BIN)/python -c "import shutil; from dea_ic_cli.compiled import cache_root; \
	  shutil.rmtree(cache_root(), ignore_errors=True); print('removed', cache_root())"
	find dea_ic_cli tests -name '*.nb[ic]' -delete

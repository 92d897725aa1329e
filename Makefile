# dea-ic experiment graph: specs/*.yaml in, results/<spec>/ out.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= results
SPEC   ?= specs/fig8a.yaml
JOBS   ?= $(shell nproc 2>/dev/null || echo 2)

.PHONY: help setup demo test bench all docs clean

help:  ## list the targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 10

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)  ## create .venv and install dea-ic with its test extras

demo: $(STAMP)  ## design, simulate and report the default spec (SPEC=specs/fig8a.yaml)
	$(BIN)/dea-ic design $(SPEC) --out $(OUT)
	$(BIN)/dea-ic simulate --out $(OUT)
	$(BIN)/dea-ic report --out $(OUT)

test: $(STAMP)  ## run the test suite
	$(BIN)/python -m pytest -q

bench: $(STAMP)  ## design and simulation benchmarks -> benchmarks/out/
	$(BIN)/python benchmarks/bench_design.py
	$(BIN)/python benchmarks/bench_sim.py

all: $(STAMP)  ## design -> simulate -> report every spec in specs/ (skips up-to-date results)
	$(BIN)/dea-ic batch specs --out $(OUT) --jobs $(JOBS)

docs: $(STAMP)  ## regenerate the key tables of docs/spec.md from the spec dataclasses
	$(BIN)/python docs/build_spec_doc.py

clean:  ## remove generated results and benchmark outputs (not the venv)
	rm -rf $(OUT) benchmarks/out

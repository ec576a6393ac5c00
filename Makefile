# itmcd: every target sets up .venv itself on a fresh machine.
VENV  ?= .venv
PY    := $(VENV)/bin/python
ITMCD := $(VENV)/bin/itmcd
STAMP := $(VENV)/.installed-stamp
SEED  ?= 0
OUT   ?= out

.PHONY: setup test lint demo bench data clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check itmcd_cli tests benchmarks data

test: lint
	$(PY) -m pytest

# The main job on shipped data: score and export the example model on its demos.
demo: $(STAMP)
	$(ITMCD) score --model data/example/model.yaml --demos data/example/demos
	$(ITMCD) export --model data/example/model.yaml --out $(OUT)/demo/export --format yaml,dot,svg --force
	@echo "exported to $(OUT)/demo/export"

# Regenerate the shipped data (seeded; see data/README.md).
data: $(STAMP)
	$(PY) data/make_example.py

bench: $(STAMP)
	$(PY) benchmarks/run.py --out results/bench.json

clean:
	rm -rf $(OUT) .pytest_cache

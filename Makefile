# Two commands: `make demo` runs the main job, `make test` runs lint + tests.
# `make demo` and `make bench` run subcommands of the package's command line (`.venv/bin/needle-gym --help`).
# Each sets itself up in a local .venv through the one constraints file.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
PIP     := $(BIN)/pip install -q -c constraints.txt
STAMP   := $(VENV)/.installed

.PHONY: demo test lint bench venv clean mutation docs

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) torch==2.13.0
	$(PIP) -e ".[rl,plots,test,distributed,docs]"
	$(BIN)/needle-gym compile  # the filters' kernel into numba's cache (its first use would compile it)
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/needle-gym demo

lint: $(STAMP)
	$(BIN)/ruff check needle_gym filters controllers scripts tests

test: lint
	$(BIN)/python -m pytest --durations=15  # the slowest tests in the log: the suite keeps under 4 minutes

# The documentation site: html and the pages' examples as doctests, warnings as errors
docs: $(STAMP)
	$(BIN)/sphinx-build -q -W --keep-going -b html docs docs/_build/html
	$(BIN)/sphinx-build -q -W --keep-going -b doctest docs docs/_build/doctest

bench: $(STAMP)
	$(BIN)/needle-gym bench

# Mutation testing (hours, outside make test): in a clone with its own .venv, so the tree under test stays fixed
# while you work; results/mutation/*.jsonl resume an interrupted run. `make mutation JOBS=2 FRACTION=0.3`
JOBS ?= 1
FRACTION ?= 1.0
MUT := /tmp/needle-gym-mutation
mutation: $(STAMP)
	rm -rf $(MUT) && git clone -q . $(MUT) && $(MAKE) -C $(MUT) venv
	mkdir -p results/mutation
	cd $(MUT) && .venv/bin/python scripts/mutation.py map --out $(CURDIR)/results/mutation/coverage.json
	cd $(MUT) && .venv/bin/python scripts/mutation.py run --map $(CURDIR)/results/mutation/coverage.json \
	  --out $(CURDIR)/results/mutation --jobs $(JOBS) --fraction $(FRACTION)
	$(BIN)/python scripts/mutation.py report --out results/mutation

clean:
	rm -rf $(VENV)

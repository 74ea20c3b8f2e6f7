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
	$(PIP) -e ".[rl,plots,test,distributed]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/needle-gym demo

lint: $(STAMP)
	$(BIN)/ruff check needle_gym filters controllers scripts tests

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/needle-gym bench

# Mutation testing (long, outside make test): run in a copy of the tree, since it rewrites the modules it mutates
MUTATE ?= controllers/bounded_fl.py:tests/test_controllers_bounded_fl.py
mutation: $(STAMP)
	rm -rf /tmp/needle-gym-mutation && git clone -q . /tmp/needle-gym-mutation
	cd /tmp/needle-gym-mutation && for pair in $(MUTATE); do \
	  $(CURDIR)/$(BIN)/python scripts/mutation.py $${pair%%:*} --tests $$(echo $${pair#*:} | tr ',' ' ') \
	    --out $(CURDIR)/results/mutation || exit 1; done

clean:
	rm -rf $(VENV)

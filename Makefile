# Two commands: `make demo` runs the main job, `make test` runs lint + tests.
# `make demo` and `make bench` run subcommands of the package's command line (`.venv/bin/needle-gym --help`).
# Each sets itself up in a local .venv through the one constraints file.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
PIP     := $(BIN)/pip install -q -c constraints.txt
STAMP   := $(VENV)/.installed

.PHONY: demo test lint bench venv clean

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

clean:
	rm -rf $(VENV)

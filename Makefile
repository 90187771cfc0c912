# jaxpre make targets. Everything runs inside .venv, created by `make install`.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
ENV     ?= halfcheetah
GAME    ?= breakout
BACKEND ?= mjx
OUTDIR  ?= runs

.PHONY: install test lint format quickstart demos demos-all demos-atari bench bench-ddpg \
        bench-acer bench-sweep sweep-paper clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check jaxpre tests experiments
	$(BIN)/ruff format --check jaxpre tests experiments

format: $(STAMP)
	$(BIN)/ruff format jaxpre tests experiments
	$(BIN)/ruff check --fix jaxpre tests experiments

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

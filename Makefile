# The two Quickstart commands: `make serve` and `make test`. Each sets up what a fresh machine lacks.
# `mypy` checks the `files` of [tool.mypy] in pyproject.toml: the whole tree, tgld/ strict.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
# The CPU build of torch (constraints.txt pins torch==2.13.0+cpu) is on this index only; PyPI's is the CUDA
# build. Asked for torch alone, with no retries and a short timeout: where the index cannot be reached (an
# offline mirror, a local wheel cache on pip's find-links), pip warns once and takes torch from there.
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_PIP_ARGS := --retries 0 --timeout 15 --no-deps -c constraints.txt --extra-index-url $(TORCH_INDEX)

.PHONY: setup serve test test-all lint bench browser simulate-demo

# A venv with the project and its pinned dependencies: torch first, the CPU build from TORCH_INDEX (its own
# dependencies come with the project, from the ordinary index), then everything else. The `postgres` extra
# (psycopg) is there for the database tests' PostgreSQL variants (.ci/run starts a server).
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q $(TORCH_PIP_ARGS) torch
	$(PIP) install -q -c constraints.txt -e '.[dev,bench,postgres]'
	touch $(STAMP)

setup: $(STAMP)

# Debian's Chromium for the browser tests (never a downloaded browser build).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
		echo "installing Debian chromium for the browser tests"; \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
		else sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; fi; }

serve: setup
	$(VENV)/bin/tgld serve

test: setup browser
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	$(PY) -m pytest

test-all: setup browser
	$(PY) -m pytest -m "slow or not slow"

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: setup
	$(VENV)/bin/tgld bench

simulate-demo: setup
	$(VENV)/bin/tgld simulate --participants 4 --trials-per-condition 1 --out out/demo

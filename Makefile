# Every target installs what is missing first, so a fresh clone needs nothing by hand.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench
BROWSER_STAMP := $(VENV)/.installed-browser
PYTEST_ARGS ?=

.PHONY: install install-bench run test lint bench replay clean

install: $(STAMP)

# torch is installed first and pinned: the CPU build lies on disk, an unpinned torch would
# pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Peers measured side by side in benchmarks/ (mpe2, vmas): benchmark-only extras.
$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	touch $(BENCH_STAMP)

install-bench: $(BENCH_STAMP)

# The main job on the embedded default: a short MASAC-vs-MADDPG run through the Ray pipeline
# (an embedded local Ray starts by itself), in a new folder under runs/ each time.
run: install
	$(VENV)/bin/swarm train --preset masac-vs-maddpg --episodes 200 \
		--out runs/demo-$$(date +%Y%m%d-%H%M%S)

# A scripted 5v5 battle's replay (Tacview ACMI and GIF) under replays/.
replay: install
	$(VENV)/bin/swarm replay --red tactical --blue greedy --seed 3 --out replays

test: install
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: install-bench
	$(PY) -m benchmarks.run

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache replays runs

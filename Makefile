# Every target installs what is missing first, so a fresh clone needs nothing by hand.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench
BROWSER_STAMP := $(VENV)/.installed-browser
POSTGRES_STAMP := $(VENV)/.installed-postgres
PYTEST_ARGS ?=
# Two pytest-xdist lanes, one per core (tests/conftest.py says which tests share a lane):
# 30-34 minutes of tests against 38-45 in one process on this project's 2-core machine
# (2026-12-24); 29-33 minutes with the bfloat16 learning tests on a CPU that runs them
# (2026-12-25). TEST_WORKERS=0 runs the suite in one process.
TEST_WORKERS ?= 2

.PHONY: install install-bench install-browser install-postgres run serve test lint bench replay clean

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

# The dashboard's browser test drives Debian's Chromium through its ChromeDriver.
$(BROWSER_STAMP): $(STAMP)
	@if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
		SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
		( $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
			$$SUDO apt-get install -y -qq chromium chromium-driver >/dev/null ) \
		|| echo "warning: could not install chromium and chromium-driver: the dashboard test will be skipped"; \
	fi
	touch $(BROWSER_STAMP)

install-browser: $(BROWSER_STAMP)

# The store's tests run against a real PostgreSQL server that they start themselves from
# Debian's postgresql package (tests/postgres.py finds its binaries on PATH or under
# /usr/lib/postgresql/*/bin); the package's own cluster service is not needed.
$(POSTGRES_STAMP): $(STAMP)
	@if ! command -v initdb >/dev/null && ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then \
		SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
		( $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
			$$SUDO apt-get install -y -qq postgresql >/dev/null ) \
		|| echo "warning: could not install postgresql: its tests will be skipped (failed in CI)"; \
	fi
	touch $(POSTGRES_STAMP)

install-postgres: $(POSTGRES_STAMP)

# The main job on the embedded default: the control plane (HTTP API and dashboard, embedded
# local Ray, SQLite in runs/swarm.db) with a short 5v5 MASAC-vs-MADDPG demo run submitted
# through its API; it prints the dashboard's address and stops when the demo run ends.
run: install
	$(VENV)/bin/swarm serve --demo --exit-after-demo

# The control plane until Ctrl-C (which suspends running runs; the next start resumes them).
serve: install
	$(VENV)/bin/swarm serve

# A scripted 5v5 battle's replay (Tacview ACMI and GIF) under replays/.
replay: install
	$(VENV)/bin/swarm replay --red tactical --blue greedy --seed 3 --out replays

test: install $(BROWSER_STAMP) $(POSTGRES_STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup $(PYTEST_ARGS)

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: install-bench
	$(PY) -m benchmarks.run

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache replays runs

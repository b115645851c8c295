# skycast: the two commands a fresh machine needs are `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: install test lint typecheck run plan-demo bench clean browser warm

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,plots,dask]'
	touch $(STAMP)

# Compile (or load from numba's cache) the planner's kernels once, before the suite, so
# that no test's subprocess or server start pays the compiler (planner/_jit.py).
warm: $(STAMP)
	@$(PY) -c "import planner; print(f'planner kernels ready in {planner.warm_up():.1f} s')"

install: $(STAMP)

# The dashboard's browser tests drive the system Chromium (Debian's package; Playwright's
# own browser download cannot work offline).  CI runs as root on a fresh machine, so it is
# installed here when missing; elsewhere the browser tests skip and say why.
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
	      || echo "make: could not install chromium; the browser tests will skip"; \
	  else echo "make: chromium is missing and this is not root; the browser tests will skip"; fi; }

# Lint and types first, so that style and types cannot drift from the suite.
test: $(STAMP) lint browser warm
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check planner service mavlink_bridge tests bench
	$(PY) -m mypy

# The service on $(HOST):$(PORT) with the embedded SQLite (./var) and a mock autopilot
# configured as vehicle "uav1"; prints the API docs URL.  Ctrl-C stops both.
run: $(STAMP) warm
	$(VENV)/bin/skycast serve --host $(HOST) --port $(PORT) --mock-vehicle uav1

plan-demo: $(STAMP)
	$(VENV)/bin/skycast plan planner/examples/paper.json

bench: $(STAMP)
	$(PY) bench/bench_planner.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

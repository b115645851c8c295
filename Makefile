# skycast: the two commands a fresh machine needs are `make run` and `make test`.
#
# Every package comes from requirements.lock (exact versions and hashes, made by `make lock`
# from pyproject.toml's ranges); the project itself is installed on top without dependencies.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
NATIVE := $(VENV)/.native-stamp
LOCK := requirements.lock
RUNTIME_LOCK := deploy/runtime.lock
HOST ?= 127.0.0.1
PORT ?= 8000
# The lock tool, itself pinned; it lives in its own venv and is only needed by `make lock`.
UV_VERSION := 0.13.15
TOOLS := .venv-tools
LATEST := .venv-latest
# `make lock` takes the newest versions pyproject.toml allows; `make lock LOCK_UPGRADE=`
# keeps every pin that still satisfies it (to add one package and move nothing else).
LOCK_UPGRADE ?= --upgrade
LOCK_TARGET := --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
	--generate-hashes --custom-compile-command "make lock" --quiet

.PHONY: install test check lint docs run plan-demo bench clean browser warm lock test-latest mosquitto

# The venv is made anew whenever the lock or the project's metadata changes, so that it
# holds exactly the lock (pip cannot remove what a newer lock no longer lists).
$(STAMP): $(LOCK) pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP) && touch $(NATIVE)

# The C kernels (planner/_native.pyx, issue 22) are built by the editable install above,
# in place; an edit of their source rebuilds them (setup.py: without a C compiler the
# install goes on, and numba serves those kernels).
# (The venv's own install above touches the stamp: no second build right after it.)
$(NATIVE): planner/_native.pyx setup.py | $(STAMP)
	@if [ $(NATIVE) -nt planner/_native.pyx ] && [ $(NATIVE) -nt setup.py ]; then :; else \
	  echo "make: rebuilding planner/_native (the C kernels)"; \
	  $(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
	    -e . && touch $(NATIVE); fi

install: $(NATIVE)

lock:
	@test -x $(TOOLS)/bin/uv && $(TOOLS)/bin/uv --version | grep -q " $(UV_VERSION) " || { \
	  rm -rf $(TOOLS) && $(PYTHON) -m venv $(TOOLS) \
	  && $(TOOLS)/bin/pip install --quiet --disable-pip-version-check uv==$(UV_VERSION); }
	$(TOOLS)/bin/uv pip compile pyproject.toml --extra dev --extra plots --extra dask \
	  --extra postgres $(LOCK_TARGET) $(LOCK_UPGRADE) -o $(LOCK)
	$(TOOLS)/bin/uv pip compile pyproject.toml deploy/build-requirements.in --extra postgres \
	  --constraint $(LOCK) $(LOCK_TARGET) $(LOCK_UPGRADE) -o $(RUNTIME_LOCK)
	@echo "make: $(LOCK) and $(RUNTIME_LOCK) written; run 'make test' before committing them"

# Compile (or load from numba's cache) the planner's kernels once, before the suite, so
# that no test's subprocess or server start pays the compiler (planner/warmup.py; the
# numba versions of the C extension's kernels too, for the fallback and the tests); and
# write the three packages' byte-code, which Python does not write where
# PYTHONDONTWRITEBYTECODE is set (issue 22: compiling them costs each process ~0.2 s).
warm: install
	@$(PY) -c "import planner; from planner import _jit; \
	  print(f'planner kernels ready in {planner.warm_up(every_path=True):.1f} s ({_jit.path()})')"
	@$(PY) -m compileall -q planner service mavlink_bridge

# The dashboard's browser tests drive the system Chromium (Debian's package; Playwright's
# own browser download cannot work offline).  CI runs as root on a fresh machine, so it is
# installed here when missing, apt's output kept in a log; elsewhere the browser tests skip
# and say why.
browser: $(STAMP)
	@command -v chromium >/dev/null 2>&1 || { \
	  log=$(VENV)/apt-chromium.log; \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    if { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; } \
	        >"$$log" 2>&1; then \
	      echo "make: installed Debian's $$(chromium --version 2>/dev/null) (apt's log: $$log)"; \
	    else echo "make: could not install chromium; the browser tests will skip. End of $$log:"; \
	      tail -n 25 "$$log"; fi; \
	  else echo "make: chromium is missing and this is not root; the browser tests will skip"; fi; }

# The MQTT feed's tests (issue 23) publish to a Mosquitto at 127.0.0.1:1883: one is started
# when none listens there (Debian's mosquitto, installed when missing as chromium is; its
# log in the venv); elsewhere the MQTT tests skip and say why.
mosquitto: $(STAMP)
	@$(PY) -c "import socket,sys; s=socket.socket(); s.settimeout(0.5); \
	  sys.exit(s.connect_ex(('127.0.0.1', 1883)))" 2>/dev/null || { \
	  log=$(VENV)/mosquitto.log; \
	  if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then \
	    if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	      { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y mosquitto; } \
	        >"$(VENV)/apt-mosquitto.log" 2>&1 \
	        || { echo "make: could not install mosquitto; the MQTT tests will skip"; \
	             tail -n 25 "$(VENV)/apt-mosquitto.log"; }; \
	    else echo "make: mosquitto is missing and this is not root; the MQTT tests will skip"; fi; \
	  fi; \
	  bin=$$(command -v mosquitto || echo /usr/sbin/mosquitto); \
	  if [ -x "$$bin" ]; then \
	    printf 'listener 1883 127.0.0.1\nallow_anonymous true\npersistence false\n' \
	      >$(VENV)/mosquitto.conf; \
	    setsid nohup "$$bin" -c $(VENV)/mosquitto.conf >"$$log" 2>&1 </dev/null & \
	    for i in 1 2 3 4 5 6 7 8 9 10; do $(PY) -c "import socket,sys; s=socket.socket(); \
	      sys.exit(s.connect_ex(('127.0.0.1', 1883)))" 2>/dev/null && break; sleep 0.5; done; \
	    echo "make: started $$bin on 127.0.0.1:1883 (log: $$log)"; fi; }

# Lint and types first, so that style and types cannot drift from the suite.
test: $(STAMP)
	@$(MAKE) --no-print-directory check

# The suite runs on 4 pytest-xdist workers (the browser tests share one, tests/conftest.py):
# most tests wait on sockets and the mock's clock, so 4 workers on 2 cores take under half
# the serial time.  `make test PYTEST_ARGS=` runs it in one process (docs/getting-started.md,
# "The test suite").
PYTEST_ARGS ?= -n 4 --dist loadgroup

check: lint docs browser mosquitto warm
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint:
	$(VENV)/bin/ruff check planner service mavlink_bridge tests bench docs
	$(PY) -m mypy
	$(VENV)/bin/lint-imports --no-logo --no-cache

# The reference site (docs/, mkdocs.yml) into site/, warnings as errors: a broken link or
# anchor, an API name or repository path that no longer exists, or a page that would load
# anything from the network fails it (docs/hooks.py).  Part of `make test`.
docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict

# Not part of CI: the newest versions pyproject.toml allows, in a venv of their own, through
# the same lint and suite.  It shows drift (a new mypy, a solver release) before a lock
# update brings it in.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --disable-pip-version-check --upgrade \
	  --upgrade-strategy eager -e '.[dev,plots,dask,postgres]'
	touch $(LATEST)/.installed-stamp
	@$(LATEST)/bin/python -m pip list --outdated --disable-pip-version-check 2>/dev/null \
	  | tail -n +3 | grep -v '^skycast ' | sed 's/^/make: held back by a range: /' || true
	SKYCAST_UNLOCKED=1 NUMBA_CACHE_DIR=$(CURDIR)/$(LATEST)/numba-cache \
	  $(MAKE) --no-print-directory VENV=$(LATEST) check

# The service on $(HOST):$(PORT) with the embedded SQLite (./var) and a mock autopilot
# configured as vehicle "uav1"; prints the API docs URL.  Ctrl-C stops both.
run: $(STAMP) warm
	$(VENV)/bin/skycast serve --host $(HOST) --port $(PORT) --mock-vehicle uav1

plan-demo: $(STAMP)
	$(VENV)/bin/skycast plan planner/examples/paper.json

bench: $(STAMP)
	$(PY) bench/bench_planner.py

clean:
	rm -rf $(VENV) $(LATEST) $(TOOLS) build site *.egg-info .pytest_cache .mypy_cache .ruff_cache

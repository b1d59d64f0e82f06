# make demo : create .venv if missing, install, run the demo on embedded defaults
# make test : same set-up, then the whole test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-loaded sim bench clean chromium image docker-engine

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,mujoco]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/teleop demo --out runs/demo

sim: $(STAMP)
	$(BIN)/teleop sim --scenario paper --out runs/sim-paper

# the cores and the lock-step runs (CPU-bound, deterministic, no ports) on two pytest-xdist workers, a file per
# worker at a time; then the node tests (real processes over Zenoh, real timing) one at a time. Both always run; the
# status is non-zero if either failed
SUITE = $(BIN)/python -m pytest -n 2 --dist loadfile tests/core tests/sim; a=$$?; \
	$(BIN)/python -m pytest tests/nodes; b=$$?; [ $$a = 0 ] && [ $$b = 0 ]

test: $(STAMP) chromium docker-engine
	@$(SUITE)

# make test-fast : the cores and the lock-step simulator only (no node processes over Zenoh, nothing marked slow)
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile -m "not network and not slow" tests/core tests/sim

# make test-loaded : the whole suite with one CPU-bound hog per core beside it, at normal priority: a test that
# passes only on an idle machine is a flaky test (CI machines are shared). The hogs stop with the suite.
test-loaded: $(STAMP) chromium docker-engine
	@n=$$(nproc); pids=""; for i in $$(seq $$n); do $(BIN)/python -c 'while 1: pass' & pids="$$pids $$!"; done; \
	trap 'kill $$pids 2>/dev/null' EXIT INT TERM; echo "test-loaded: $$n CPU hogs beside the suite"; \
	$(SUITE)

# tests/nodes/test_console.py drives Debian's chromium package headless (never a downloaded browser): installed here
# when missing and we are root with apt-get; otherwise, or if that fails, that one test skips and says why
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium (apt-get) for the console's browser test"; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
	      || echo "could not install chromium: the console's browser test will skip"; \
	  else echo "chromium is not installed: the console's browser test will skip"; fi; }

# make image : the teleop-vpm image, offline: a wheelhouse and the project's wheel from the venv, then docker build;
# when python:3.11-slim cannot be pulled, FROM an offline Debian bookworm base made once with mmdebstrap (or
# debootstrap) (docker/build_image.py)
image: $(STAMP)
	$(BIN)/python docker/build_image.py

# tests/nodes/test_compose.py runs the three containers with Debian's Docker engine (it starts dockerd itself when none
# runs, and stops it), the plain run on compose v2 (the test extra's compose-go, in the venv) and the mTLS run on
# Debian's docker-compose 1.29 (compose v1; on PATH, not the venv's compose-go script of that name: told apart by its
# version), and makes the offline base with mmdebstrap (1.4x faster than debootstrap here; build_image.py falls back
# to debootstrap without it): installed here when missing and we are root with apt-get; otherwise, or if that fails,
# those tests skip and say why (without docker-compose 1.29 both runs are on compose v2)
docker-engine:
	@pk=""; command -v dockerd >/dev/null 2>&1 || pk="$$pk docker.io"; \
	  v1=""; for c in $$(which -a docker-compose 2>/dev/null); do \
	    $$c version --short 2>/dev/null | grep -q '^1\.' && v1=$$c; done; [ -n "$$v1" ] || pk="$$pk docker-compose"; \
	  command -v mmdebstrap >/dev/null 2>&1 || pk="$$pk mmdebstrap"; \
	  if [ -n "$$pk" ]; then \
	    if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	      echo "installing$$pk (apt-get) for the container tests"; \
	      { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$pk >/dev/null; } \
	        || echo "could not install$$pk: the container tests that need it will skip"; \
	    else echo "$$pk not installed: the container tests that need it will skip"; fi; fi

bench: $(STAMP)
	for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache wheelhouse dist

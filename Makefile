# make demo : create .venv if missing, install, run the demo on embedded defaults
# make test : same set-up, then the whole test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test sim bench clean chromium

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

test: $(STAMP) chromium
	$(BIN)/python -m pytest

# tests/test_console.py drives Debian's chromium package headless (never a downloaded browser): installed here
# when missing and we are root with apt-get; otherwise, or if that fails, that one test skips and says why
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium (apt-get) for the console's browser test"; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
	      || echo "could not install chromium: the console's browser test will skip"; \
	  else echo "chromium is not installed: the console's browser test will skip"; fi; }

bench: $(STAMP)
	for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache

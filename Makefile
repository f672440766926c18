# One-command set-up on a fresh clone: `make run` serves the dashboard, `make test` runs everything.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PORT   ?= 5006
# The matrices here are tiny: BLAS threads only fight the numba threads for the two cores.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: install run test test-fast lint bench warm chromium clean reproduce screenshots

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Re-install when pyproject.toml changes.
$(VENV)/.installed: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test,bench,jax]'
	touch $@

install: $(VENV)/.installed

# Debian's chromium for the Playwright browser tests (never `playwright install`).
chromium:
	@if [ -x /usr/bin/chromium ]; then echo "chromium: $$(/usr/bin/chromium --version 2>/dev/null)"; \
	elif [ "$$(id -u)" = "0" ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	else echo "Debian's chromium is missing: run 'sudo apt-get install -y chromium chromium-driver'"; exit 1; fi

# Compile (and cache) the numba kernels once, so the first page opens fast.
warm: install
	$(PY) -m engine warm

# Local only by default: README "Serving it to others" shows how to open it to a network.
ADDRESS ?= 127.0.0.1
ORIGINS ?= 127.0.0.1:$(PORT) localhost:$(PORT)
run: warm
	$(VENV)/bin/panel serve app --address $(ADDRESS) --port $(PORT) \
	  $(foreach origin,$(ORIGINS),--allow-websocket-origin=$(origin)) \
	  --static-dirs assets=./assets

lint: install
	$(VENV)/bin/ruff check .

# The tests that drive no browser run on WORKERS pytest-xdist workers, each test file whole
# on one (its module-scoped fixtures start once); the browser tests then run in one process,
# as each page's server, Chromium and the lag monitor's 1 s stall check want a core each.
WORKERS ?= 2
PYTEST  := $(PY) -m pytest -n $(WORKERS) --dist loadfile

test: install chromium
	$(VENV)/bin/ruff check .
	$(PYTEST) -m "not browser"
	$(PY) -m pytest -m browser

# The README's pictures (assets/screenshot.png, story.png, presenter.png) from the browser
# tests that take them; a plain `make test` writes its screenshots to test-artifacts/ only.
screenshots: install chromium
	UPDATE_SCREENSHOT=1 $(PY) -m pytest tests/browser/test_dashboard.py \
	  tests/browser/test_story_browser.py -k "readme or network_matters or presenter"

test-fast: install
	$(PYTEST) -m "not browser and not slow"

# The bench extras (sdeint, psutil, jax: the JAX peer is measured) and gcc for the SIMD C
# reference (glibc's libmvec comes with libc6-dev); apt only when gcc is missing and we are root.
bench: install
	@command -v gcc >/dev/null || { if [ "$$(id -u)" = "0" ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc libc6-dev >/dev/null; \
	  else echo "gcc is missing: run 'sudo apt-get install -y gcc libc6-dev'"; exit 1; fi; }
	$(PY) -m benchmarks

# The engine writes the data (npz, summary.json); app.report draws the figures from it.
reproduce: install
	$(PY) -m engine reproduce --out reproduce-out
	$(PY) -m app.report reproduce-out

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info
	find . -name __pycache__ -prune -exec rm -rf {} +

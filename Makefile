# Two commands set up everything on a fresh machine (see README.md):
#   make serve   start the workbench on the embedded default cell (datasets/puma560-sim)
#   make test    run the whole test suite, headless-browser tests included
# Both create the local virtual environment .venv and install what they need into it (chromium too).

VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin
CELL ?=
HOST ?= 127.0.0.1
PORT ?= 8080

.PHONY: serve test bench lint chromium

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

# The Report step's PDF download prints with chromium: serve installs it as test does, but starts without it
# (everything but the PDF works) when it cannot be installed here.
serve: $(BIN)/.installed
	@$(MAKE) --no-print-directory chromium || echo "robocal: chromium could not be installed, so the PDF" \
	  "download will not work (everything else does): run 'sudo apt-get install chromium', then make serve again"
	$(BIN)/robocal serve $(CELL) --host $(HOST) --port $(PORT)

# The browser tests drive Debian's chromium (never a downloaded browser build).
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq chromium >/dev/null; }

# Two test workers on two cores: one BLAS thread each, or the camera bundles' BLAS threads fight for the cores.
test: $(BIN)/.installed chromium
	@OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 tests; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "no tests were collected: failing"; exit 1; fi; exit $$rc

lint: $(BIN)/.installed
	$(BIN)/ruff check calib app tests
	$(BIN)/pyright calib app

bench: $(BIN)/.installed
	$(BIN)/python -m tests.bench

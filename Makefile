# pihr — quick start: `make demo`, `make test`. Both set up .venv first when it is missing.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
CORE   := $(VENV)/.installed-core

# bash for `set -o pipefail` (a pip that fails fails the install, whatever its output goes through).
SHELL  := /bin/bash

.PHONY: demo test bench venv clean

# pip's output, a line per stage instead of several per package: the packages as pip collects
# them (with the size of each download), as they come (python -u; awk would buffer its input).
# pip's stderr (the build's warnings) goes to $(PIP_LOG), shown only when pip fails.
PIP_LOG := $(VENV)/pip.log
PIP := set -o pipefail; PYTHONUNBUFFERED=1 $(BIN)/python -m pip
define PIP_PROGRESS_PY
import re, sys
at = ""
def stage(name):
    global at
    if name != at:
        print(("\n" if at else "") + "  " + name, end="", flush=True)
        at = name
for line in sys.stdin:
    words = line.split()
    if line.startswith("Obtaining "):
        stage("preparing the build of pihr ...")
    elif line.startswith(("Collecting ", "Processing ")):
        stage("collecting:")
        print(" " + re.split(r"-[0-9]|[<>=!~;\[(]", words[1].rsplit("/", 1)[-1])[0], end="", flush=True)
    elif re.match(r" +Downloading .*\.whl \(", line):
        print(" (" + line.rsplit("(", 1)[1].strip(), end="", flush=True)
    elif line.startswith("Building wheels for collected"):
        stage("building pihr ...")
    elif line.startswith("Installing collected packages"):
        stage(f"installing {len(words) - 3} packages ...")
    elif line.startswith("Successfully installed"):
        print(" done", flush=True)
        at = ""
if at:
    print()
endef
export PIP_PROGRESS_PY
PIP_PROGRESS := $(BIN)/python -u -c "$$PIP_PROGRESS_PY"
INSTALL = $(PIP) install --progress-bar off $(1) 2>$(PIP_LOG) | $(PIP_PROGRESS) \
          || { cat $(PIP_LOG) >&2; echo "make: pip failed (its output above, and in $(PIP_LOG))" >&2; exit 1; }

# The demo needs the core install only; the tests need every extra ('.[dev]').
$(CORE): pyproject.toml
	@if test -x $(BIN)/python; then echo "make: updating $(VENV) (pyproject.toml changed)"; \
	 else echo "make: setting up $(VENV) (first run only, about 2 minutes)..." && $(PYTHON) -m venv $(VENV); fi
	@echo "make: updating pip"
	@$(PIP) install --quiet --upgrade pip 2>$(PIP_LOG) || { cat $(PIP_LOG) >&2; exit 1; }
	@echo "make: installing pihr and its core dependencies (numpy, scipy, fastapi, uvicorn, ...)"
	@$(call INSTALL,-e .)
	@touch $(CORE)
	@echo "make: $(VENV) is ready"

$(STAMP): $(CORE)
	@echo "make: installing the extras the tests need ('.[dev]': pandas, matplotlib, pytest, playwright, ...)"
	@$(call INSTALL,-e '.[dev]')
	@touch $(STAMP)

venv: $(STAMP)

# The main job on embedded defaults: the server and two bot users playing the chess scene over
# real WebSockets on loopback, one line per move, then the summary table.
demo: $(CORE)
	$(BIN)/pihr demo --json runs/demo.json

test: $(STAMP)
	$(BIN)/python -m pytest tests

bench: $(STAMP)
	$(BIN)/python bench/decisions.py --json runs/bench/decisions.json
	$(BIN)/python bench/decisions.py --seed 1 --candidates 850 950 --json runs/bench/decisions-900.json

clean:
	rm -rf $(VENV) runs .pytest_cache

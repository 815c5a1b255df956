# pihr — quick start: `make demo`, `make test`. Both set up .venv first when it is missing.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
CORE   := $(VENV)/.installed-core

.PHONY: demo test bench venv clean

# The demo needs the core install only; the tests need every extra ('.[dev]').
$(CORE): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	@touch $(CORE)

$(STAMP): $(CORE)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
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

# Two commands a new user needs: `make demo` and `make test`. Both create .venv themselves.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test,ray]'
	touch $@

.PHONY: install demo test test-quick bench clean train-tiny
install: $(BIN)/.installed

demo: install
	$(BIN)/langauto run --agent expert --tier tiny --towns Town01 Town02 --reps 1 --workers 2 --out out/demo/expert
	$(BIN)/langauto run --agent bevdriver --tier tiny --towns Town01 Town02 --reps 1 --workers 2 --out out/demo/bevdriver

test: install
	$(BIN)/python -m pytest -q

test-quick: install  # the quick tier: pure and small-World tests, no training, no whole-tier runs
	$(BIN)/python -m pytest -q -m "not slow"

bench: install
	$(BIN)/python bench/sim_step.py
	$(BIN)/python bench/render.py

# The reference recipe: from nothing to a trained BEVDriver-tiny checkpoint on 2 CPU cores (bevdriver/recipe.py;
# `bevdriver recipe --list` names the others). It never touches the committed checkpoint: publishing the result
# is its own step, `bevdriver publish $(TINY_DATA) --results RUN...` (docs/bevdriver.md).
TINY_DATA ?= data/tiny
RECIPE ?= tiny
train-tiny: install
	$(BIN)/bevdriver recipe $(RECIPE) --out $(TINY_DATA) --quiet

clean:
	rm -rf $(VENV) *.egg-info

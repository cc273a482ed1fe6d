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

.PHONY: install demo test bench clean
install: $(BIN)/.installed

demo: install
	$(BIN)/langauto run --agent expert --tier tiny --towns Town01 Town02 --reps 1 --workers 2 --out out/demo

test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/python bench/sim_step.py
	$(BIN)/python bench/render.py

clean:
	rm -rf $(VENV) *.egg-info

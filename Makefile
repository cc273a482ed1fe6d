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

.PHONY: install demo test bench clean train-tiny
install: $(BIN)/.installed

demo: install
	$(BIN)/langauto run --agent expert --tier tiny --towns Town01 Town02 --reps 1 --workers 2 --out out/demo/expert
	$(BIN)/langauto run --agent bevdriver --tier tiny --towns Town01 Town02 --reps 1 --workers 2 --out out/demo/bevdriver

test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/python bench/sim_step.py
	$(BIN)/python bench/render.py

# The reference recipe: from nothing to a trained BEVDriver-tiny checkpoint on 2 CPU cores (see README).
TINY_TOWNS ?= Town01 Town02 Town03 Town04 Town06 Town07 Town10
TINY_DATA ?= data/tiny
ENC_STEPS ?= 2500
PIPE_STEPS ?= 3500
train-tiny: install
	test -f $(TINY_DATA)/llm/pretrain.json || $(BIN)/bevdriver build-llm $(TINY_DATA)/llm --steps 300
	$(BIN)/langauto collect --split train --towns $(TINY_TOWNS) --count 1 --workers 2 --quiet --out $(TINY_DATA)/train
	$(BIN)/bevdriver train-encoder --data $(TINY_DATA)/train --out $(TINY_DATA)/encoder --steps $(ENC_STEPS) \
		--batch-size 16 --threads 2 --workers 0 --llm-path $(TINY_DATA)/llm --quiet
	$(BIN)/bevdriver train --data $(TINY_DATA)/train --init $(TINY_DATA)/encoder/checkpoint --out $(TINY_DATA)/pipeline \
		--steps $(PIPE_STEPS) --batch-size 8 --history 16 --threads 2 --workers 0 --quiet
	$(BIN)/python -m bevdriver.publish $(TINY_DATA) bevdriver/checkpoints/tiny \
		"make train-tiny TINY_TOWNS='$(TINY_TOWNS)' TINY_DATA=$(TINY_DATA) ENC_STEPS=$(ENC_STEPS) PIPE_STEPS=$(PIPE_STEPS)"

clean:
	rm -rf $(VENV) *.egg-info

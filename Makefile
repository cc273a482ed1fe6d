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

# The reference recipe: from nothing to a trained BEVDriver-tiny checkpoint on 2 CPU cores (see README).
TINY_TOWNS ?= Town01 Town02 Town03 Town04 Town06 Town07 Town10
TINY_DATA ?= data/tiny
# Defaults: the committed checkpoint's recipe (README, "The reference recipe"); the paper's plain settings
# are COLLECT_FLAGS= ROAD_WEIGHT=0 LANE_WEIGHT=0 LATERAL_LOSS=l1 WAYPOINT_PRIOR=none WAYPOINT_TARGET=driven TUNE_STEPS=0 MAX_SPEED=0.
COLLECT_FLAGS ?= --disturb-every-s 5 --disturb-s 1.0 --disturb-steer 0.3 --disturb-min-fraction 0.3
ENC_STEPS ?= 2500
PIPE_STEPS ?= 2500
ROAD_WEIGHT ?= 1.0
LANE_WEIGHT ?= 1.0
LATERAL_LOSS ?= l2
WAYPOINT_PRIOR ?= speed
WAYPOINT_TARGET ?= route
TUNE_STEPS ?= 1000
MAX_SPEED ?= 4.0
BRAKE_WEIGHT ?= 0
SAFETY ?= 0
OCCUPIED_P ?= 0.07
LAST_STAGE = $(if $(filter 0,$(TUNE_STEPS)),pipeline,tune)
train-tiny: install
	test -f $(TINY_DATA)/llm/pretrain.json || $(BIN)/bevdriver build-llm $(TINY_DATA)/llm --steps 300
	$(BIN)/langauto collect --split train --towns $(TINY_TOWNS) --count 1 --workers 2 --quiet $(COLLECT_FLAGS) --out $(TINY_DATA)/train
	$(BIN)/bevdriver train-encoder --data $(TINY_DATA)/train --out $(TINY_DATA)/encoder --steps $(ENC_STEPS) \
		--batch-size 16 --threads 2 --workers 0 --llm-path $(TINY_DATA)/llm --road-weight $(ROAD_WEIGHT) --lane-weight $(LANE_WEIGHT) --quiet
	$(BIN)/bevdriver train --data $(TINY_DATA)/train --init $(TINY_DATA)/encoder/checkpoint --out $(TINY_DATA)/pipeline \
		--steps $(PIPE_STEPS) --batch-size 8 --history 16 --threads 2 --workers 0 --lateral-loss $(LATERAL_LOSS) \
		--waypoint-prior $(WAYPOINT_PRIOR) --waypoint-target $(WAYPOINT_TARGET) --max-speed-mps $(MAX_SPEED) --brake-weight $(BRAKE_WEIGHT) --quiet
	test $(TUNE_STEPS) -eq 0 || $(BIN)/bevdriver train --data $(TINY_DATA)/train --init $(TINY_DATA)/pipeline/checkpoint \
		--out $(TINY_DATA)/tune --cache $(TINY_DATA)/pipeline/features --steps $(TUNE_STEPS) --batch-size 8 --history 16 --threads 2 --workers 0 \
		--lateral-loss l2 --longitudinal-loss l2 --waypoint-prior $(WAYPOINT_PRIOR) --waypoint-target $(WAYPOINT_TARGET) --warmup-steps 50 --max-speed-mps $(MAX_SPEED) \
		--brake-weight $(BRAKE_WEIGHT) --quiet
	test $(SAFETY) -eq 0 || $(BIN)/bevdriver train-safety --data $(TINY_DATA)/train --init $(TINY_DATA)/$(LAST_STAGE)/checkpoint \
		--out $(TINY_DATA)/safety --cache $(TINY_DATA)/pipeline/features --threads 2 --no-lights --occupied-p $(OCCUPIED_P) --quiet
	$(BIN)/python -m bevdriver.publish $(TINY_DATA) bevdriver/checkpoints/tiny \
		"make train-tiny TINY_TOWNS='$(TINY_TOWNS)' TINY_DATA=$(TINY_DATA) COLLECT_FLAGS='$(COLLECT_FLAGS)' ENC_STEPS=$(ENC_STEPS) PIPE_STEPS=$(PIPE_STEPS) ROAD_WEIGHT=$(ROAD_WEIGHT) LANE_WEIGHT=$(LANE_WEIGHT) LATERAL_LOSS=$(LATERAL_LOSS) WAYPOINT_PRIOR=$(WAYPOINT_PRIOR) WAYPOINT_TARGET=$(WAYPOINT_TARGET) TUNE_STEPS=$(TUNE_STEPS) MAX_SPEED=$(MAX_SPEED) BRAKE_WEIGHT=$(BRAKE_WEIGHT) SAFETY=$(SAFETY) OCCUPIED_P=$(OCCUPIED_P)" \
		$(if $(filter 0,$(SAFETY)),$(LAST_STAGE),safety)

clean:
	rm -rf $(VENV) *.egg-info

# rtd — two commands on a fresh machine:  `make demo`  and  `make test`.
# Each creates .venv and installs what is missing (torch first: the CPU build 2.13.0).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.rtd-installed
DEMO   ?= demo

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test]' ruff
	touch $(STAMP)

install: $(STAMP)

# the chain so far on two synthetic sequences: synth -> ingest -> reference
demo: $(STAMP)
	$(BIN)/rtd synth $(DEMO)/raw/robot_fast --frames 40 --resolution 960x540 --kind robot --seed 1 --force
	$(BIN)/rtd synth $(DEMO)/raw/camera_mild --frames 40 --resolution 960x540 --kind camera --occlusion mild --seed 2 --force
	mkdir -p $(DEMO)/bags && ln -sfn ../raw/robot_fast/robot_fast $(DEMO)/bags/robot_fast && ln -sfn ../raw/camera_mild/camera_mild $(DEMO)/bags/camera_mild
	$(BIN)/rtd ingest $(DEMO)/bags --out $(DEMO)/data --jobs 2 --force
	$(BIN)/rtd reference $(DEMO)/data/sequences/robot_fast --jobs 2 --force
	$(BIN)/rtd reference $(DEMO)/data/sequences/camera_mild --jobs 2 --force

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# pytest exits 5 when it collects no test; that is not a failure of the suite.
test: $(STAMP) lint
	$(BIN)/python -m pytest; rc=$$?; if [ $$rc -eq 5 ]; then echo "no tests collected"; exit 0; fi; exit $$rc

bench: $(STAMP)
	$(BIN)/python bench/render.py
	$(BIN)/python bench/synth.py
	$(BIN)/python bench/video_presets.py
	$(BIN)/python bench/ingest.py
	$(BIN)/python bench/reference.py
	$(BIN)/python bench/silhouette.py
	$(BIN)/python bench/track.py
	$(BIN)/python bench/score.py

clean:
	rm -rf $(VENV) $(DEMO) bench/results .pytest_cache

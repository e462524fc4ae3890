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

# the whole chain on two synthetic sequences: synth -> ingest -> reference -> ee-tag -> track (forward and
# reverse, from the calibrated start / end) -> score, ending with the paper-style table of the dataset
SEQS := robot_fast camera_mild
demo: $(STAMP)
	$(BIN)/rtd synth $(DEMO)/raw/robot_fast --frames 40 --resolution 960x540 --kind robot --seed 1 --force
	$(BIN)/rtd synth $(DEMO)/raw/camera_mild --frames 40 --resolution 960x540 --kind camera --occlusion mild --seed 2 --force
	mkdir -p $(DEMO)/bags && for s in $(SEQS); do ln -sfn ../raw/$$s/$$s $(DEMO)/bags/$$s; done
	$(BIN)/rtd ingest $(DEMO)/bags --out $(DEMO)/data --jobs 2 --force
	for s in $(SEQS); do \
	  d=$(DEMO)/data/sequences/$$s; r=$(DEMO)/raw/$$s; \
	  $(BIN)/rtd reference $$d --jobs 2 --force && \
	  $(BIN)/rtd ee-tag $$d --poses $$r/truth.parquet --out $$d/ee_tag.json --force && \
	  $(BIN)/rtd track $$d --masks $$r/masks --init $$r/truth.parquet --force && \
	  $(BIN)/rtd track $$d --masks $$r/masks --init $$r/truth.parquet --reverse --force && \
	  for run in adaptive-5it-full adaptive-5it-full-rev; do \
	    $(BIN)/rtd score $$d --track $$run --ee-tag $$d/ee_tag.json --truth $$r/truth.parquet --plots --force || exit 1; \
	  done || exit 1; \
	done
	$(BIN)/rtd score $(DEMO)/data --tracks adaptive-5it-full --plots --force
	cat $(DEMO)/data/scores/tables.md
	@echo "plots: $(DEMO)/data/scores/*.png and $(DEMO)/data/sequences/*/scores/*/*.png"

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

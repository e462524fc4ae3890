# rtd — two commands on a fresh machine:  `make demo`  and  `make test`.
# Each creates .venv and installs what is missing (torch first: the CPU build 2.13.0).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.rtd-installed
DEMO   ?= demo

.PHONY: install demo test test-fast lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test]' ruff 'mypy==2.5.0'
	touch $(STAMP)

install: $(STAMP)

# the whole chain on two synthetic sequences through pipelines/default.yaml, with no ground truth: ingest ->
# reference -> calibrate (start, end) -> ee-tag -> track (forward from the start calibration, reverse from the end
# one) -> fuse -> score -> the paper-style tables of the dataset (also scored against the synthetic truth).
# A second `make demo` reruns only what changed (demo/data/rtd.lock); `rtd status` says what that would be.
SEQS := robot_fast camera_mild
demo: $(STAMP)
	$(BIN)/rtd synth $(DEMO)/raw/robot_fast --frames 40 --resolution 960x540 --kind robot --seed 1 --force
	$(BIN)/rtd synth $(DEMO)/raw/camera_mild --frames 40 --resolution 960x540 --kind camera --occlusion mild --seed 2 --force
	$(BIN)/rtd run pipelines/default.yaml --data $(DEMO)/data --sources $(DEMO)/raw --jobs 2
	cat $(DEMO)/data/scores/tables.md
	@echo "plots: $(DEMO)/data/scores/*.png and" $(foreach s,$(SEQS),"$(DEMO)/data/sequences/$(s)/scores/*/*.png")
	@echo "report: $(DEMO)/data/report/index.html (open it from disk)"

# ruff, then mypy on robotrack_data and tracking ([tool.mypy] in pyproject.toml: default strictness; mypy pinned
# above, since a newer release may find more)
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# pytest exits 5 when it collects no test; that is not a failure of the suite.
test: $(STAMP) lint
	$(BIN)/python -m pytest; rc=$$?; if [ $$rc -eq 5 ]; then echo "no tests collected"; exit 0; fi; exit $$rc

# the tests not marked slow (no end-to-end run of a stage on a synthesised bag, none over about 3 s), on 2 workers:
# the edit-test loop, 70-110 s on 2 cores (README); `make test` runs everything, one test at a time, and is what CI runs
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q -n 2

bench: $(STAMP)
	$(BIN)/python bench/render.py
	$(BIN)/python bench/synth.py
	$(BIN)/python bench/video_presets.py
	$(BIN)/python bench/ingest.py
	$(BIN)/python bench/reference.py --suite
	$(BIN)/python bench/silhouette.py
	$(BIN)/python bench/track.py
	$(BIN)/python bench/pipeline.py
	$(BIN)/python bench/live.py
	$(BIN)/python bench/calibrate.py
	$(BIN)/python bench/score.py
	$(BIN)/python bench/dataset.py

clean:
	rm -rf $(VENV) $(DEMO) bench/results .pytest_cache

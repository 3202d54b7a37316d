# Two commands do everything on a fresh machine: `make demo` and `make test` (`make lint` checks the code's style).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SHARED ?= ../shared
# Two pytest-xdist workers: the tests that start ROS nodes run in one (one after another), the rest in both.
TEST_WORKERS ?= 2

.PHONY: venv lint test demo model bench bench-nodes bench-two-robots open-set-table clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

# ruff with the rules and line length of ruff.toml, on the package, tests, scripts, launch files and docs' scripts
lint: venv
	$(BIN)/ruff check .

test: venv
	$(BIN)/python -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist loadgroup --durations=15 test

# The demo needs nothing but this checkout: it simulates a sunny test run (seed 7) and classifies it live
# with the bundled model, then writes the report to demo-out/ (replacing the previous demo's folder).
demo: venv
	$(BIN)/place-recognition demo --out demo-out --overwrite

# The bundled model models/default: trained on a simulated cloudy run at 0.98 m (seed 1, the natural
# pace of about 1050 frames), both cues. One thread for BLAS keeps the numbers identical run to run.
MODEL_RUN := build/sim-cloudy-0.98-seed1
model: venv
	rm -rf $(MODEL_RUN)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/place-recognition simulate $(MODEL_RUN) \
	    --lighting cloudy --camera-height 0.98 --seed 1 --quiet
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/place-recognition train $(MODEL_RUN)/places.lst \
	    --out models/default --overwrite --cues crfh,sift --every 5 --folds 5 --seed 0 --method moaa --quiet

# The open-set table of docs/open-set.md: renders the simulated sets into build/open-set/ (kept for the
# next run), rates them with the bundled model, trains a multifloor model on ../shared, and rewrites the
# table (about an hour and three quarters on 2 cores the first time; a progress line per step).
open-set-table: venv
	$(BIN)/python scripts/open_set_table.py --shared $(SHARED) --out build/open-set

bench-nodes: venv
	SHARED=$(SHARED) scripts/bench_nodes.sh out/bench_nodes

bench-two-robots: venv
	SHARED=$(SHARED) scripts/bench_two_robots.sh out/bench_two_robots

clean:
	rm -rf $(VENV) build install log *.egg-info

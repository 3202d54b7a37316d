# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
SHARED ?= ../shared
STAMP  := $(VENV)/.installed

.PHONY: venv test demo bench bench-nodes clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

test: venv
	$(BIN)/python -m pytest -q -p no:cacheprovider test

demo: venv
	$(BIN)/place-recognition demo --shared $(SHARED)

bench-nodes: venv
	SHARED=$(SHARED) scripts/bench_nodes.sh out/bench_nodes

clean:
	rm -rf $(VENV) build install log *.egg-info

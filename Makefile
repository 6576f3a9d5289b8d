# ts-pdc-cosim: `make demo` runs the main job, `make test` the tests. Both create .venv if missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean install

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# the winning design (guaranteed cost, docs/design.md), certified for the 1 ms Gauss-Seidel loop it runs;
# a plain `cosim run` stays the paper-replication design
demo: $(STAMP)
	$(BIN)/python -m cosim run --objective cost --structure reduced4 --certify-step 1e-3

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) results build fmus/*.fmu

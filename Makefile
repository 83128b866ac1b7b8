# The two commands of the README. Each makes its own virtual environment (.venv) and
# installs the project into it, so both work on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export DVC_NO_ANALYTICS := 1
export RERUN_ANALYTICS := 0

.PHONY: run test venv clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python
	$(BIN)/python -m pip install --quiet --no-compile -c constraints.txt -e ".[dev]"

## Set up and run the main job: the DVC pipeline on its default profile (params.yaml).
run: venv
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/dvc repro && $(BIN)/python -m pipelines.summary

## Set up and run the test suite: every test, on TEST_WORKERS processes (pytest-xdist; a test
## module stays on one worker, so its module fixtures are built once).
TEST_WORKERS ?= 2
test: venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

clean:
	rm -rf $(VENV) .pytest_cache

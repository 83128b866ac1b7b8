# The two commands of the README. Each makes its own virtual environment (.venv) and
# installs the project into it, so both work on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export DVC_NO_ANALYTICS := 1
export RERUN_ANALYTICS := 0

.PHONY: run test venv system-packages constraints clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# pyrealsense2 (a dependency) loads libusb-1.0.so.0: Debian's libusb-1.0-0, installed here when
# missing and we run as root; otherwise one line says what to run.
LIBUSB_PACKAGE := libusb-1.0-0

venv: $(BIN)/python system-packages
	$(BIN)/python -m pip install --quiet --no-compile -c constraints.txt -e ".[dev]"

system-packages:
	@if ! (ldconfig -p || /sbin/ldconfig -p) 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing $(LIBUSB_PACKAGE) (pyrealsense2 needs libusb-1.0.so.0)"; \
	    apt-get install -y -qq $(LIBUSB_PACKAGE) >/dev/null 2>&1 || \
	      { apt-get update -qq && apt-get install -y -qq $(LIBUSB_PACKAGE); }; \
	  else \
	    echo "libusb-1.0.so.0 is missing: pyrealsense2 will not import; run: sudo apt-get install -y $(LIBUSB_PACKAGE)"; \
	  fi; \
	fi

## Set up and run the main job: the DVC pipeline on its default profile (params.yaml).
run: venv
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/dvc repro && $(BIN)/python -m pipelines.summary

## Set up and run the test suite: every test, on TEST_WORKERS processes (pytest-xdist; a test
## module stays on one worker, so its module fixtures are built once).
TEST_WORKERS ?= 2
test: venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

## Pin every installed package at its version (after an upgrade): the pins above the marker line of
## constraints.txt stay, the rest is pip freeze; then re-record dvc.lock with `make run`.
PINNED_APART := torch|torchvision|hypothesis|pyrealsense2|toppra
constraints: venv
	{ sed -n '1,/^# --- below: pinned by make constraints ---$$/p' constraints.txt; \
	  $(BIN)/python -m pip freeze --exclude-editable | grep -v -i -E '^($(PINNED_APART))=='; } > constraints.txt.new
	mv constraints.txt.new constraints.txt

clean:
	rm -rf $(VENV) .pytest_cache

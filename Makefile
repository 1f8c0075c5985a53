# Two commands: `make demo` and `make test`. Each creates .venv/ if absent and installs the project.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Versions tested are pinned in constraints.txt; pyproject.toml holds the lower bounds.
PIP_INSTALL := $(BIN)/pip install --quiet --disable-pip-version-check -c constraints.txt

.PHONY: demo test test-all clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check --upgrade pip

$(VENV)/.installed-base: $(BIN)/python pyproject.toml constraints.txt
	$(PIP_INSTALL) -e .
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed-base
	$(PIP_INSTALL) -e '.[test,reference]'
	touch $@

demo: $(VENV)/.installed-base
	@mkdir -p out
	$(BIN)/scatter-render data/scenes/default.json -o out/demo.exr --png out/demo.png

# The fast suite plus the slow tests CI keeps (those marked `slow and ci`), one worker per core
# (pytest-xdist): most of a test's time is XLA compiling, which runs on one thread.
test: $(VENV)/.installed-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n auto -m "not slow or ci" --durations=25

test-all: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q -n auto

clean:
	rm -rf $(VENV) out

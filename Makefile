# Two commands from a fresh clone: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -c "from ddrobot.simulation import compile_kernels; compile_kernels()"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/ddrobot reproduce

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check ddrobot controllers tests

bench: $(STAMP)
	$(BIN)/ddrobot bench

clean:
	rm -rf $(VENV) out

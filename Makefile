PY ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: test demo lint venv-runtime venv-full clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Runtime only: what runs on the truck (no torch).
venv-runtime: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .

# Everything: runtime, training (torch CPU 2.13.0), Ray, Foxglove and test tools.
venv-full: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[train,test,cluster,live]'

lint: venv-full
	$(BIN)/ruff check gateway models replay tests

test: venv-full
	$(BIN)/ruff check gateway models replay tests
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not hil"
	$(BIN)/python -m pytest -q -m hil

demo: venv-runtime
	$(BIN)/npc demo --out out/demo

clean:
	rm -rf out .pytest_cache

# Every target creates .venv on a fresh machine and installs what it needs.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-quick bench kernels clean

$(BIN)/python:
	$(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# torch is pinned here (the CPU wheel on this machine's disk); pyproject carries a range.
# The editable install leaves the packages as source; byte-compile them as a wheel install does, so
# a process started where PYTHONDONTWRITEBYTECODE=1 (this machine) does not compile every module
# again (≈ 0.1 CPU-s in each solver process; a stale file is compiled in memory, as ever).
# `mpigen warmup` compiles the solver's numba kernels into numba's cache (≈ 45 s once), so the first
# job loads them instead of compiling them in every solver process (first commit ≈ 3 s, not ≈ 45 s).
PACKAGES := core mpigen robot scenes experts datagen schemas training
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[test]"
	$(BIN)/python -m compileall -q $(PACKAGES)
	$(BIN)/mpigen warmup
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/mpigen generate

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

test-quick: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow and not ray" tests

# Speed claims: each script writes bench/results/<topic>.json and prints a markdown table.
bench: $(STAMP)
	$(BIN)/python bench/robot.py
	$(BIN)/python bench/scenes.py
	$(BIN)/python bench/kernels.py
	$(BIN)/python bench/experts.py --quick
	$(BIN)/python bench/plan.py --quick
	$(BIN)/python bench/datagen.py
	$(BIN)/python bench/loader.py
	$(BIN)/python bench/train.py

# numba caches a kernel by its own source file only (not the modules it inlines): after editing a
# kernel module, drop every cached kernel and compile them again (CONTRIBUTING.md)
kernels: $(STAMP)
	find $(PACKAGES) -name '*.nbi' -delete -o -name '*.nbc' -delete
	$(BIN)/mpigen warmup

clean:
	rm -rf $(VENV) data build *.egg-info

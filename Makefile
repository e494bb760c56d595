# Two entry points for a fresh machine (see README):
#   make review   install the product and run the main job on the bundled default flight
#   make test     install the test dependencies (Python packages, and Debian's chromium for the screenshot test
#                 where the machine allows) and run ruff, mypy and the test suite
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: review test install install-dev browser lint bench accuracy baselines fuzz clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

install: $(BIN)/python
	$(BIN)/python -m pip install --quiet .

install-dev: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev]"

browser:
	bash scripts/ensure_browser.sh

review: install
	$(BIN)/palletrone-review

lint: install-dev
	$(BIN)/ruff check .
	$(BIN)/mypy palletrone_logs
	$(BIN)/mypy replay ident dashboards

test: lint browser
	$(BIN)/python -m pytest -q tests

bench: install-dev
	$(BIN)/python benchmarks/bench_load.py --markdown benchmarks/out/load.md
	$(BIN)/python benchmarks/bench_replay.py --markdown benchmarks/out/replay.md
	$(BIN)/python benchmarks/bench_ident.py --markdown benchmarks/out/ident.md
	$(BIN)/python benchmarks/bench_compare.py --markdown benchmarks/out/compare.md
	$(BIN)/python benchmarks/bench_review.py --markdown benchmarks/out/review.md

accuracy: install-dev
	$(BIN)/python benchmarks/bench_accuracy.py --flights 200 --seed 0 --jobs 2 --quiet --markdown benchmarks/out/accuracy.md > /dev/null

fuzz: install-dev
	$(BIN)/python benchmarks/fuzz_readers.py --cases 10000 --seed 1 --markdown benchmarks/out/fuzz_readers.md

baselines: install-dev
	$(BIN)/palletrone-ident regress sample_logs --baselines tests/baselines --update

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache

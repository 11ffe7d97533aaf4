# torchrl_wamopd — every target does its own set-up first and is idempotent.
VENV ?= .venv
PY := $(VENV)/bin/python
# Extra pytest arguments, e.g. `make test PYTEST_ARGS="-m 'not slow'"`.
PYTEST_ARGS ?=
# pytest-xdist workers (one per core of the 2-core reference machine); a test file
# stays on one worker, so its module fixtures (envs, a Ray cluster) are built once.
TEST_WORKERS ?= 2
# Extra quickstart arguments, e.g. `make quickstart QUICKSTART_ARGS="--task PushCube-v1"`.
QUICKSTART_ARGS ?=

.PHONY: install test lint quickstart format clean

install:
	@bash scripts/install.sh

lint: install
	$(PY) -m ruff check torchrl_wamopd tests examples benchmarks scripts
	$(PY) -m ruff format --check torchrl_wamopd tests examples benchmarks scripts

format: install
	$(PY) -m ruff check --fix torchrl_wamopd tests examples benchmarks scripts
	$(PY) -m ruff format torchrl_wamopd tests examples benchmarks scripts

test: install lint
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

quickstart: install
	$(VENV)/bin/wamopd quickstart $(QUICKSTART_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info

# The README's two commands: `make demo` (set up + run the main job) and `make test`.
VENV ?= .venv
PSS := $(VENV)/bin/pss
PY := $(VENV)/bin/python

.PHONY: demo test setup setup-dev bases bench lint clean

setup:
	@scripts/bootstrap.sh fetch

setup-dev:
	@scripts/bootstrap.sh dev,robomimic,fetch,ray

demo: setup
	$(PSS) demo

test: setup-dev
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q --durations=15

bases: setup-dev
	scripts/make_bases.sh

bench: setup-dev
	$(PY) benchmarks/decode.py

lint: setup-dev
	$(VENV)/bin/ruff check src tests benchmarks

clean:
	rm -rf $(VENV) build dist src/*.egg-info

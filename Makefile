# part-perception: the two quick-start commands are `make serve` and `make test`.
VENV    ?= .venv
PYTHON  ?= python3
HOST    ?= 127.0.0.1
PORT    ?= 8000
MODEL   ?= models/part-perception.onnx
# Perceive processes for `make serve`: one a core (docs/deploy.md; PROCESSES=0: the frames in the HTTP process).
PROCESSES ?= $(shell nproc 2>/dev/null || echo 1)
# The machine keeps a CPU build of torch on disk; point pip at it when present.
PIP_FLAGS := $(if $(wildcard /opt/wheels),--find-links /opt/wheels,)
BIN := $(VENV)/bin
# One install into the venv at a time: `make serve` and `make test` started together (two shells) take turns
# on this lock instead of running two pips over the same site-packages.
LOCKED := flock $(abspath $(VENV)).lock

.PHONY: serve test lint format openapi model clean

$(BIN)/pip:
	$(LOCKED) sh -c 'test -x $(BIN)/pip || { $(PYTHON) -m venv $(VENV) && $(BIN)/pip install --quiet --upgrade pip; }'

$(VENV)/.runtime: pyproject.toml | $(BIN)/pip
	$(LOCKED) $(BIN)/pip install --quiet $(PIP_FLAGS) -e .
	touch $@

$(VENV)/.dev: pyproject.toml | $(BIN)/pip
	$(LOCKED) $(BIN)/pip install --quiet $(PIP_FLAGS) -e '.[train,test,scale]'
	touch $@ $(VENV)/.runtime

## Start the service on the shipped model at http://$(HOST):$(PORT)
serve: $(VENV)/.runtime
	$(BIN)/part-serve --host $(HOST) --port $(PORT) --model $(MODEL) --perceive-processes $(PROCESSES)

## Lint and run the whole test suite
test: $(VENV)/.dev
	$(BIN)/ruff check .
	$(BIN)/pytest -q

lint: $(VENV)/.dev
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(VENV)/.dev
	$(BIN)/ruff format .

## Regenerate the committed OpenAPI document
openapi: $(VENV)/.runtime
	$(BIN)/part-serve openapi openapi/openapi.json

## Five-minute training: 1,000 scenes, 3 minutes of training, export and evaluation in runs/quick
.PHONY: quick-model
quick-model: $(VENV)/.dev
	PATH=$(abspath $(BIN)):$$PATH bash training/quick_recipe.sh

## The whole recipe: generate data, train, evaluate, export into models/
model: $(VENV)/.dev
	PATH=$(abspath $(BIN)):$$PATH bash training/recipe.sh

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

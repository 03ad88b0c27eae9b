# MLF-ST: the user's entry points. Everything installs itself into .venv on first use.
SHELL := bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export PATH := $(abspath $(BIN)):$(PATH)

EXPERIMENT ?=
OVERRIDES ?=
PARAMS_ARGS := $(if $(EXPERIMENT),experiment=$(EXPERIMENT)) $(OVERRIDES)

.PHONY: help install data params repro repro-check studies test test-fast lint ui server \
	dashboard bench bench-monitor bench-validate data-download clean live vendor screenshots \
	bench-live portable bench-readers bench-mavlink

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-14s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@# a pip new enough for editable pyproject installs (Python 3.11's own is: nothing to fetch)
	$(BIN)/python -m pip install -q 'pip>=23'
	@# torch pinned to the CPU wheel (the package's range admits it), in the same resolution as
	@# the package: one pip run. --no-compile: Python compiles a module when it is first imported,
	@# not every file of every package at install (the tests write that bytecode even under
	@# PYTHONDONTWRITEBYTECODE: tests/conftest.py)
	$(BIN)/python -m pip install -q --no-compile torch==2.13.0 -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)  ## create .venv and install the project

data: $(STAMP)  ## dvc pull the raw flights into data/raw
	$(BIN)/dvc pull data.dvc

params: $(STAMP)  ## compose conf/ into params.yaml (EXPERIMENT=paper, OVERRIDES="train.lr=1e-3")
	$(BIN)/mlfst params $(PARAMS_ARGS)

# mlfst repro: dvc repro's stages with the DAG's two independent arms side by side, one per core
# (src/mlfst/repro.py); `dvc repro` runs the same stages one at a time, to the same figures
repro: data params  ## the whole pipeline: raw flights to an evaluated, tracked model
	$(BIN)/mlfst repro

repro-check: repro  ## make repro, then exit 1 unless its metrics are byte for byte the committed dvc.lock's
	$(BIN)/mlfst repro-check

# mlfst repro --studies: the pipeline as make repro runs it, then the studies two at a time
# (they read only the pipeline's outputs), then their report
studies: data params  ## make repro, then the leave-one-value-out studies, single-task models, other split seeds and their report (about half an hour more): reports/studies/
	$(BIN)/mlfst repro --studies

# The tests' files spread over TEST_WORKERS processes (pytest-xdist; auto: one per core). A file's
# tests stay in one process, so a module's fixture (a tiny project's `mlfst repro`) is built once;
# the longest files start first (tests/conftest.py). TEST_WORKERS=1: one process, no xdist.
TEST_WORKERS ?= auto
PYTEST := $(BIN)/python -m pytest -q $(if $(filter 1,$(TEST_WORKERS)),-p no:xdist,-n \
	$(TEST_WORKERS) --dist loadfile --no-loadscope-reorder)

test: $(STAMP)  ## every test (CI's command): servers, DVC, DDP and all (TEST_WORKERS=auto)
	$(PYTEST)

test-fast: $(STAMP)  ## the unit and small integration tests, not marked slow (BENCHMARKS.md)
	$(PYTEST) -m "not slow"

lint: $(STAMP)  ## ruff
	$(BIN)/ruff check src tests

ui: $(STAMP)  ## the MLflow UI over this project's runs, on http://127.0.0.1:5000
	@echo "runs: http://127.0.0.1:5000/#/experiments?workflowType=machine_learning"
	$(BIN)/mlflow ui --backend-store-uri sqlite:///$(abspath mlflow.db) --host 127.0.0.1 --port 5000

# make server: the team's MLflow server (README "Team setup"). BACKEND_STORE: its PostgreSQL
# database; ARTIFACTS: where it keeps the artefacts it proxies (a folder, or s3://bucket/path);
# HOST=0.0.0.0 (with ALLOWED_HOSTS=name:port) to serve other machines; AUTH=basic-auth for
# MLflow's users and passwords (MLFLOW_AUTH_CONFIG_PATH, MLFLOW_FLASK_SERVER_SECRET_KEY).
BACKEND_STORE ?= postgresql+psycopg://mlflow@127.0.0.1:5432/mlflow
ARTIFACTS ?= $(abspath mlartifacts-server)
# Only `make server HOST=...` opens it to other machines, never a HOST the shell happens to export.
ifneq ($(origin HOST),command line)
HOST := 127.0.0.1
endif
PORT ?= 5000
ALLOWED_HOSTS ?=
AUTH ?=

server: $(STAMP)  ## a team MLflow server on PostgreSQL (BACKEND_STORE, ARTIFACTS, HOST, PORT, AUTH)
	$(BIN)/mlflow server --backend-store-uri '$(BACKEND_STORE)' --artifacts-destination \
		'$(ARTIFACTS)' --host $(HOST) --port $(PORT) $(if $(ALLOWED_HOSTS),--allowed-hosts \
		'$(ALLOWED_HOSTS)') $(if $(AUTH),--app-name $(AUTH))

dashboard: $(STAMP)  ## optuna-dashboard over the tuning studies (STORAGE), on http://127.0.0.1:8080
	$(BIN)/optuna-dashboard '$(or $(STORAGE),optuna-journal.log)' --host 127.0.0.1 --port 8080

bench: data  ## stage wall time and peak memory, training throughput, and bench-monitor: see BENCHMARKS.md
	$(BIN)/python -m mlfst.bench
	$(BIN)/python -m mlfst.bench_monitor

bench-monitor: $(STAMP)  ## mlfst monitor: one drone's step latency, 10/100/1000-drone throughput
	$(BIN)/python -m mlfst.bench_monitor

bench-validate: data  ## peak memory of mlfst validate on a 200 MB flight (a real one repeated): see BENCHMARKS.md
	$(BIN)/python -m mlfst.bench_validate build/bench/long_flight.csv --mb 200
	/usr/bin/time -v $(BIN)/mlfst validate build/bench/long_flight.csv 2>&1 | grep -E 'usable|Maximum resident|Elapsed'

# make live FLIGHTS="data/raw/flights/17.csv data/raw/flights/77.csv" LIVE_ARGS="--alert"
FLIGHTS ?= data/raw/flights/17.csv data/raw/flights/77.csv
LIVE_ARGS ?= --alert
LIVE_PORT ?= 8050

live: $(STAMP)  ## mlfst live over two replayed test flights (FLIGHTS, LIVE_ARGS) on http://127.0.0.1:8050
	$(BIN)/mlfst live $(FLIGHTS) --port $(LIVE_PORT) $(LIVE_ARGS)

vendor:  ## fetch the page's Leaflet and uPlot from npm into src/mlfst/live/static/vendor (committed)
	scripts/vendor.sh

screenshots: $(STAMP)  ## docs/live-*.png from a real replay (models/model.ckpt or MODEL=, data/raw, chromium)
	$(BIN)/python -m mlfst.live.screenshots $(if $(MODEL),--model '$(MODEL)')

bench-live: $(STAMP)  ## mlfst live: 200 drones at 10 Hz for a minute in Chromium (lag, CPU, memory)
	$(BIN)/python -m mlfst.live.bench

data-download: $(STAMP)  ## fetch the official flights.zip and parameters.csv (needs internet)
	$(BIN)/mlfst data-download --dest data/raw

portable: $(STAMP) params  ## the portable model (no battery, no wind inputs) alone: models_portable/
	$(BIN)/dvc repro portable-train

bench-readers: $(STAMP)  ## reader throughput on a long DataFlash log and tlog written from CMU flights
	$(BIN)/python scripts/bench_readers.py

bench-mavlink: data  ## mlfst monitor --mavlink: 20 vehicles at 10 Hz for a minute on one UDP link, messages lost
	$(BIN)/python scripts/bench_mavlink.py

clean:  ## remove derived data, models and reports (keeps data/raw, mlflow.db)
	rm -rf data/prepared data/labelled data/splits data/windows models models_leave_out models_portable studies/single_task studies/leave_out \
		studies/seeds reports/*

# make tune N_TRIALS=40 STUDY=wide WORKERS=2 TUNE_OVERRIDES="tune.space.lr.high=1e-2 model.lstm1=128"
# Empty variables leave the value to conf/tune/default.yaml.
N_TRIALS ?=
STUDY ?=
WORKERS ?=
STORAGE ?=
TUNE_OVERRIDES ?=
TUNE_ARGS := $(if $(N_TRIALS),--n-trials $(N_TRIALS)) $(if $(STUDY),--study $(STUDY)) \
	$(if $(WORKERS),--workers $(WORKERS)) $(if $(STORAGE),--storage '$(STORAGE)')

.PHONY: tune
tune: data params  ## Optuna study (N_TRIALS, STUDY, WORKERS, STORAGE, TUNE_OVERRIDES): conf/experiment/tuned.yaml
	$(BIN)/dvc repro split
	$(BIN)/mlfst tune $(TUNE_ARGS) -- $(PARAMS_ARGS) $(TUNE_OVERRIDES)

# make serve SERVE_MODEL=models:/mlfst@challenger SERVE_PORT=5002: the registered model over
# HTTP (README "Serving"), from this project's store unless MLFLOW_TRACKING_URI names another.
SERVE_MODEL ?= models:/mlfst@champion
SERVE_PORT ?= 5001

.PHONY: serve
serve: $(STAMP)  ## mlflow models serve over models:/mlfst@champion on http://127.0.0.1:5001
	MLFLOW_TRACKING_URI="$${MLFLOW_TRACKING_URI:-sqlite:///$(abspath mlflow.db)}" \
		$(BIN)/mlflow models serve -m '$(SERVE_MODEL)' --env-manager local \
		--host 127.0.0.1 --port $(SERVE_PORT)

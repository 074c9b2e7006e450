# phasebench: `make all` runs the main job on the committed reference data, `make test` the tests.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PRESET ?= paper
JOBS ?= $(shell nproc)
STAMP := $(VENV)/.installed
SLURM_STAMP := $(VENV)/.installed-slurm

.PHONY: help setup test cluster-test all dem calibrate figures bench clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-13s %s\n", $$1, $$2}'

setup: $(STAMP) /usr/bin/yade ## install YADE (Debian) and the package into .venv (idempotent)
	@$(PY) -m constitutive.aot_build  # the model's ahead-of-time kernels (a no-op when current)

/usr/bin/yade:
	@if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends yade >/dev/null
	@yade --version | head -1

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $@

test: setup ## run the tests (model, pipeline and reduced-size YADE runs)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q --durations=25

# SLURM 22.05, munge and MariaDB from Debian (their services are not started: the test starts
# its own daemons in work/cluster/ and stops them), and the SLURM executor plugin into .venv
cluster-test: setup /usr/sbin/slurmdbd $(SLURM_STAMP) ## the tiny campaign slice on a one-node SLURM cluster started here, against a local run
	bash dem/cluster/cluster_test.sh

/usr/sbin/slurmdbd:
	@if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends \
	  slurm-wlm slurmdbd munge mariadb-server >/dev/null

$(SLURM_STAMP): pyproject.toml $(STAMP)
	$(PY) -m pip install -q -e '.[slurm]'
	@touch $@

all: setup ## calibrate if missing or its inputs changed (by content), then every figure and figures/REPORT.md
	$(VENV)/bin/phasebench calibrate --preset $(PRESET) --if-stale
	$(VENV)/bin/phasebench figures --preset $(PRESET) --if-calibrated

# The calibration tests of Section 4 first (H_0-10_1, H_0-10_5: upstream of these two cooling
# tests, so prioritized with them), each cooling run as soon as its heating's end state is
# there (an end state is in work/ only, so it should not have to outlive a session), then the
# rest of the DAG.
DEM_FIRST ?= C_10-0_6 C_10-0_9
# JOBS YADE runs at a time; one more core slot for the cheap jobs (finalize, tables), which
# would otherwise wait hours for a YADE run to end before its table lands in data/
dem: setup ## regenerate the DEM reference data of PRESET (default paper) with JOBS YADE runs at a time
	$(PY) -m pipeline.snakemake_lock  # the lock a killed run left (the end of a session), never a live run's
	$(VENV)/bin/snakemake -s dem/Snakefile --cores $$(( $(JOBS) + 1 )) --resources yade=$(JOBS) \
	  --config preset=$(PRESET) --keep-going \
	  --prioritize $(foreach t,$(DEM_FIRST),data/dem/$(PRESET)/$(t).csv) $(DEM_ARGS)

calibrate: setup ## fit the model to the DEM of PRESET (Section 4)
	$(VENV)/bin/phasebench calibrate --preset $(PRESET)

figures: setup ## draw every figure and figures/REPORT.md from the data of PRESET
	$(VENV)/bin/phasebench figures --preset $(PRESET)

bench: setup ## benchmarks: model speed per test, DEM steps/s and overhead
	$(PY) bench/bench_model.py
	$(PY) bench/bench_dem.py

clean: ## remove scratch DEM runs (work/) and caches, never the committed data
	rm -rf work .pytest_cache

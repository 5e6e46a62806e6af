# granflow: two commands do everything on a fresh machine.
#   make run    install what is missing, then run the default sweep (config/config.yaml)
#   make test   install what is missing, then run the test suite
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
CORES ?= 2
STAMP := $(VENV)/.granflow-installed

.PHONY: run test test-fast test-slurm setup lammps venv bench clean

# CONFIG, WORKDIR and TARGET pick another sweep, folder and target (the resume test
# runs a tiny one).
# A Snakemake that was killed leaves its lock: granflow.cli.locks removes it first when no
# Snakemake (nor a job it started) is alive for WORKDIR, and names the one that is;
# profiles/default sets rerun-incomplete, so the same `make run` resumes. The config is
# checked by `granflow cases` first: a YAML bomb that Snakemake's own parser would end
# in a traceback (deep nesting, bytes that are not UTF-8) is refused on one line.
CONFIG ?= config/config.yaml
WORKDIR ?= .
TARGET ?=

run: setup
	$(PY) -m granflow.cli cases $(CONFIG) > /dev/null
	$(PY) -m granflow.cli.locks $(WORKDIR)
	$(VENV)/bin/snakemake --cores $(CORES) --configfile $(CONFIG) --directory $(WORKDIR) $(TARGET)

# one pytest session for all of it: the SLURM tests compare their smoke run through sbatch
# with the session's local smoke run (conftest.smoke_run) instead of running a second one;
# the 15 slowest tests are listed at the end (where the suite's time goes)
test: setup
	bash tests/browser/install.sh
	bash tests/slurm/install.sh
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest -q -m "slurm or not slurm" --durations=15

test-fast: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest -q -m "not workflow and not slurm"

test-slurm: setup
	bash tests/slurm/install.sh
	$(VENV)/bin/pytest -q -m slurm tests/test_slurm.py

setup: lammps venv

# Debian's LAMMPS (lmp) and Open MPI (mpirun), installed only when absent. With
# GRANFLOW_LMP or GRANFLOW_MPIRUN set (a site module's binaries, no root needed) nothing
# is installed: the named binaries (the other one from PATH) must exist.
lammps:
	@if [ -n "$$GRANFLOW_LMP$$GRANFLOW_MPIRUN" ]; then \
	  lmp="$${GRANFLOW_LMP:-lmp}"; mpi="$${GRANFLOW_MPIRUN:-mpirun}"; \
	  command -v "$$lmp" >/dev/null || { echo "make: lmp not found: GRANFLOW_LMP=$${GRANFLOW_LMP:-(unset, lmp on PATH)}" >&2; exit 2; }; \
	  command -v "$$mpi" >/dev/null || { echo "make: mpirun not found: GRANFLOW_MPIRUN=$${GRANFLOW_MPIRUN:-(unset, mpirun on PATH)}" >&2; exit 2; }; \
	  echo "using lmp $$(command -v "$$lmp") and mpirun $$(command -v "$$mpi") (no apt)"; \
	else \
	  command -v lmp >/dev/null && command -v mpirun >/dev/null || { \
	    echo "installing Debian's lammps and openmpi-bin"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq lammps openmpi-bin; }; \
	fi

# The virtual environment with pinned dependencies; redone only when a pin changes.
venv: $(STAMP)

$(STAMP): requirements.txt requirements.lock pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt -c requirements.lock
	$(PY) -m pip install -q --no-deps -e .
	touch $(STAMP)

bench: setup
	$(PY) -m benchmarks.bench_parse
	$(PY) -m benchmarks.bench_cg

clean:
	rm -rf results logs .snakemake

# make test / make demo set everything up from a fresh clone: a Python >= 3.12, a virtual
# environment in .venv and the package with dolfinx (the dolfinx-solver-real wheel).
# Users with dolfinx from apt or conda: make test EXTRAS=dev,fast VENV_FLAGS=--system-site-packages
# The fast extra is Shewchuk's Triangle (non-commercial licence): EXTRAS=fenicsx,dev leaves it
# out and the remesher triangulates with gmsh / Qhull.
VENV ?= .venv
EXTRAS ?= fenicsx,dev,fast
VENV_FLAGS ?=
comma := ,
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
MPIEXEC ?= $(if $(wildcard $(VENV)/bin/mpiexec),$(VENV)/bin/mpiexec,mpiexec)
PYTEST_ARGS ?=
# the serial tests run in this many worker processes (pytest-xdist; 1: in this process)
TEST_JOBS ?= 2
DEMO_OUT ?= demo_output

.PHONY: all setup test test-fast test-serial test-mpi test-mpi3 demo lint format bench figures verification-table clean

all: test

$(STAMP): pyproject.toml
	@PYBIN=$$(scripts/find-python) || exit 1; \
	  echo "using $$PYBIN ($$($$PYBIN --version))"; \
	  [ -x $(PY) ] || $$PYBIN -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	@touch $@

setup: $(STAMP)

test: test-serial test-mpi test-mpi3

test-serial: $(STAMP)
	$(PY) -m pytest $(if $(filter-out 1,$(TEST_JOBS)),-n $(TEST_JOBS)) $(PYTEST_ARGS)

test-mpi: $(STAMP)
	$(MPIEXEC) -n 2 $(PY) -m mpi4py -m pytest -m mpi -p no:cacheprovider $(PYTEST_ARGS)

# the remesher, the particle cloud and the grains spread over three ranks (an odd count, a rank with two
# neighbours)
test-mpi3: $(STAMP)
	$(MPIEXEC) -n 3 $(PY) -m mpi4py -m pytest -m mpi -p no:cacheprovider \
	  tests/test_distributed_remesh.py tests/test_distributed_memory.py tests/test_spread_run.py \
	  tests/test_distributed_grains.py tests/test_spread_grains_run.py tests/test_spread_exchange.py \
	  --deselect "tests/test_spread_run.py::test_the_spread_column_follows_the_one_rank_run[memory]" \
	  --deselect "tests/test_spread_grains_run.py::test_spread_grains_follow_the_rank_0_grains[cloud]" \
	  $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

demo: $(STAMP)
	$(VENV)/bin/pfemdem run cases/demo.toml --out $(DEMO_OUT) --overwrite

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(PY) benchmarks/fluid_solver.py

# every PNG of README.md and docs/ from the commands that make it (scripts/figures.py)
figures: $(STAMP)
	$(PY) scripts/figures.py

# README's verification table: run the tests and write what each measured
verification-table: $(STAMP)
	$(PY) scripts/verification_table.py

clean:
	rm -rf $(VENV) build dist *.egg-info $(DEMO_OUT)

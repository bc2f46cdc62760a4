# Single entry point.  `make demo`: set up and run the main demo; `make test`: set up and run the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
MPIRUN := $(VENV)/bin/mpirun
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow
export OMP_NUM_THREADS ?= 1

.PHONY: setup demo test test-serial test-mpi docs benchmark docker-check clean

setup:
	bash scripts/setup-env.sh

demo: setup
	$(PY) -m fenicsfiber sweep demos/continuum_sweep.toml --quiet

test: setup test-serial test-mpi docs

test-serial:
	$(PY) -m pytest -q tests

test-mpi:
	$(MPIRUN) -n 2 $(PY) -m pytest -q -x tests

# the manual: warnings are errors, every code reference must resolve; its demo pages run the demos
docs: setup
	$(PY) -m sphinx -W --keep-going -n -q -b html docs docs/_build/html

benchmark: setup
	$(PY) benchmarks/continuum_error_vs_time.py

docker-check:
	bash docker/check.sh

clean:
	rm -rf results docs/_build

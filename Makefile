# The two commands of the README: `make demo` (the main job) and `make test`.
# Both set up a fresh machine first (apt packages, venv, pinned pip set).
VENV ?= .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
export MESA_SHADER_CACHE_DIR ?= $(CURDIR)/.cache/mesa

.PHONY: setup demo test test-slow lint bench clean

setup:
	@scripts/setup.sh $(VENV)

# Main job: collect a PickCube source demo and save a picture of it.
demo: setup
	$(PY) scripts/collect.py --env DemoGen/PickCube-v0 --episodes 1 --seed 0 \
		--out data/source/pick_cube.zarr --overwrite --png outputs/pick_cube_source.png

test: setup
	$(PY) -m pytest -q -p no:cacheprovider --timeout 900

test-slow: setup
	$(PY) -m pytest -q -m slow --timeout 3600

lint: setup
	$(VENV)/bin/ruff check demogen_gym scripts tests benchmarks
	$(VENV)/bin/ruff format --check demogen_gym scripts tests benchmarks

bench: setup
	$(PY) benchmarks/run_all.py

clean:
	rm -rf data outputs .pytest_cache

# The two commands of the README: `make demo` (the main job) and `make test`.
# Both set up a fresh machine first (apt packages, venv, pinned pip set).
VENV ?= .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
export MESA_SHADER_CACHE_DIR ?= $(CURDIR)/.cache/mesa

.PHONY: setup demo test test-slow lint docs bench clean

setup:
	@scripts/setup.sh $(VENV)

# Main job: collect one PickCube source demo -> generate 100 -> validate in sim -> pictures.
TASK ?= DemoGen/PickCube-v0
NAME ?= pick_cube
N ?= 100
demo: setup
	$(PY) scripts/collect.py --env $(TASK) --episodes 1 --seed 0 \
		--out data/source/$(NAME).zarr --overwrite --png outputs/$(NAME)_source.png
	$(PY) scripts/generate.py --source data/source/$(NAME).zarr --n $(N) --mode random --seed 0 \
		--out data/generated/$(NAME).zarr --overwrite
	$(PY) scripts/validate.py --dataset data/generated/$(NAME).zarr --report outputs/$(NAME)_validation.json --overwrite
	$(PY) scripts/visualize.py --dataset data/source/$(NAME).zarr --generated data/generated/$(NAME).zarr \
		--report outputs/$(NAME)_validation.json --out outputs/$(NAME)_generated.png --overwrite

test: setup
	$(PY) -m pytest -q -p no:cacheprovider --timeout 900

test-slow: setup
	$(PY) -m pytest -q -m slow --timeout 3600

lint: setup
	$(VENV)/bin/ruff check demogen_gym scripts tests benchmarks studies
	$(VENV)/bin/ruff format --check demogen_gym scripts tests benchmarks studies

# The docs site (mkdocs.yml) into site/; --strict: any warning, e.g. a broken link, fails it.
docs: setup
	DISABLE_MKDOCS_2_WARNING=true NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

bench: setup
	$(PY) benchmarks/run_all.py

clean:
	rm -rf data outputs site .pytest_cache

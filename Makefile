# Two commands on a fresh machine: `make run` and `make test` (see README).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test demo venv sample clean

venv: $(STAMP)

# Re-install whenever pyproject.toml changes; editable so the sources are the code that runs.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@# the retargeting IK's compiled steps into numba's cache now, not on first use (~10 s)
	$(PY) -c "from stylemotion.retarget import boxqp; boxqp.compiled_kernel()"
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/stylemotion-app projects/folk_dance.smproj

test: $(STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m stylemotion.demo out

# Regenerate the bundled synthetic sample (resources/samples/folk_dance.bvh).
sample: $(STAMP)
	$(VENV)/bin/stylemotion sample folk-dance --bpm 100 --cycles 4 --seed 0 -o resources/samples/folk_dance.bvh --project projects/folk_dance.smproj

clean:
	rm -rf $(VENV) out .pytest_cache

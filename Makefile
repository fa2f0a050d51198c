# Two commands on a fresh machine: `make run` (whole pipeline on the built-in synthetic dataset)
# and `make test`. Torch is pinned to the CPU wheel first; an unpinned torch pulls a CUDA build.
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0
UV ?= uv==0.13.15
export DVC_NO_ANALYTICS := 1
# uv installs without bytecode; where PYTHONDONTWRITEBYTECODE is set, each of the pipeline's 33
# processes would compile numpy, zarr, dask, numba, typer... from source again (about 1 s a stage).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: install run test bench clean

# pip takes the CPU torch wheel from this machine's disk; uv then installs the rest in seconds (pip
# needs about a minute), and pip does it where uv cannot reach the index.
$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q "$(TORCH)" "$(UV)"
	$(VENV)/bin/uv pip install -q --python $(PY) -e ".[dev]" || $(PY) -m pip install -q -e ".[dev]"
	touch $@

install: $(VENV)/.installed

# Each stage appends its wall and CPU time and peak memory to benchmarks/results/pipeline_stages.jsonl.
run: install
	mkdir -p benchmarks/results
	PATH="$(abspath $(VENV))/bin:$$PATH" LSVO_STAGE_LOG="$(abspath benchmarks/results/pipeline_stages.jsonl)" dvc repro

# pytest exits 5 when it collects nothing: that is a failure here, loudly.
test: install
	$(PY) -m pytest -q; rc=$$?; if [ $$rc -eq 5 ]; then echo "error: no tests collected" >&2; exit 1; fi; exit $$rc

bench: install
	$(PY) -m benchmarks.run_all

clean:
	rm -rf $(VENV)

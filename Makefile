# Two commands on a fresh machine: `make run` (whole pipeline on the built-in synthetic dataset)
# and `make test`. requirements.lock pins every dependency, and TORCH the CPU wheel (an unpinned
# torch pulls a CUDA build).
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0
UV ?= uv==0.13.15
export DVC_NO_ANALYTICS := 1
# uv installs without bytecode; where PYTHONDONTWRITEBYTECODE is set, each of the pipeline's 34
# processes would compile numpy, zarr, dask, numba, typer... from source again (about 1 s a stage).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: install lock run study test test-fast bench clean

# requirements.lock pins every dependency of the project and of its dev extra, with hashes (make
# lock). Torch is not in it (nor triton, nvidia-*, cuda-*: only its CUDA build needs them): pip takes
# $(TORCH) after the lock, the CPU wheel from this machine's disk (uv does not look there), with its
# own dependencies already satisfied by the lock. uv installs the lock in seconds (pip needs about two
# minutes), and pip does it where uv cannot reach the index. --no-deps: the lock, nothing resolved.
$(VENV)/.installed: requirements.lock pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q "$(UV)" || true
	$(VENV)/bin/uv pip install -q --python $(PY) --require-hashes --no-deps -r requirements.lock \
	  || $(PY) -m pip install -q --require-hashes --no-deps -r requirements.lock
	$(PY) -m pip install -q "$(TORCH)"
	$(VENV)/bin/uv pip install -q --python $(PY) --no-deps --no-build-isolation -e . \
	  || $(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(PY) -m pip check || { echo "error: requirements.lock does not cover pyproject.toml: run make lock" >&2; exit 1; }
	touch $@

# Refreshes requirements.lock from pyproject.toml (dependencies and the dev extra) for CPython 3.11,
# with hashes, keeping the current pins where they still fit (LOCK_FLAGS=--upgrade: newest releases).
# Resolved against $(TORCH) for torch's own dependencies, then torch, triton, nvidia-* and cuda-* are
# dropped. It needs uv and the index; commit the lock with the pyproject.toml change.
LOCK_FLAGS ?=
lock:
	test -x $(VENV)/bin/uv || { python3 -m venv $(VENV) && $(PY) -m pip install -q "$(UV)"; }
	echo "$(TORCH)" > $(VENV)/lock-constraints.txt
	if [ -f requirements.lock ]; then cp requirements.lock $(VENV)/requirements.lock.new; else rm -f $(VENV)/requirements.lock.new; fi
	$(VENV)/bin/uv pip compile -q pyproject.toml --extra dev -c $(VENV)/lock-constraints.txt \
	  --python-version 3.11 --generate-hashes --custom-compile-command "make lock" $(LOCK_FLAGS) \
	  -o $(VENV)/requirements.lock.new
	awk 'BEGIN { print "# torch ($(TORCH) in the Makefile) is installed by pip after this lock; torch, triton,"; \
	             print "# nvidia-* and cuda-* (its CUDA build) are left out. Refresh: make lock." } \
	     /^[A-Za-z0-9]/ { skip = ($$1 ~ /^(torch|triton)==/ || $$1 ~ /^(nvidia|cuda)-/) } !skip' \
	  $(VENV)/requirements.lock.new > $(VENV)/requirements.lock.cut
	mv $(VENV)/requirements.lock.cut requirements.lock
	rm -f $(VENV)/requirements.lock.new $(VENV)/lock-constraints.txt
	@echo "requirements.lock: $$(grep -c '^[A-Za-z0-9]' requirements.lock) packages pinned"

install: $(VENV)/.installed

# Each stage appends its wall and CPU time and peak memory to benchmarks/results/pipeline_stages.jsonl.
run: install
	mkdir -p benchmarks/results
	PATH="$(abspath $(VENV))/bin:$$PATH" LSVO_STAGE_LOG="$(abspath benchmarks/results/pipeline_stages.jsonl)" dvc repro

# The study profile as a DVC experiment in this workspace: params.yaml keeps profile study and three
# seeds afterwards (`git checkout HEAD -- params.yaml` returns to quick, also after an interrupted run, which
# leaves params.yaml staged; both stay in DVC's run cache).
study: install
	mkdir -p benchmarks/results
	PATH="$(abspath $(VENV))/bin:$$PATH" LSVO_STAGE_LOG="$(abspath benchmarks/results/pipeline_stages.jsonl)" \
	  dvc exp run -S profile=study -S 'train.seeds=[0,1,2]'

# pytest with $(1) and the 25 slowest durations; its exit code 5 (nothing collected) is a failure here, loudly.
PYTEST = $(PY) -m pytest -q --durations=25 $(1); rc=$$?; \
  if [ $$rc -eq 5 ]; then echo 'error: no tests collected (pytest $(1))' >&2; exit 1; fi; exit $$rc
# The unit tier: everything but the tests marked slow (the end-to-end pipeline runs, the public FlowNet
# files, the Dask process cluster, the process drills: training beside a busy process, the flow store's
# SIGKILL, the two-process render), one pytest-xdist worker per CPU,
# each test file on one worker (its module fixtures computed once); the aim is 3 minutes on 2 cores. The
# slow tier runs one test at a time: each uses every core (a pipeline, or a load on purpose), and some
# hold wall-clock bounds.
UNIT_TIER := -m "not slow" -n auto --dist loadfile

# ruff (pyproject.toml's rules) first, then the unit tier, then the slow tier (not run when the unit tier fails).
test: install
	$(PY) -m ruff check .
	$(call PYTEST,$(UNIT_TIER))
	$(call PYTEST,-m slow)

test-fast: install
	$(PY) -m ruff check .
	$(call PYTEST,$(UNIT_TIER))

bench: install
	$(PY) -m benchmarks.run_all

clean:
	rm -rf $(VENV)

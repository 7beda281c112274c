# panda bench — the two commands of the README are `make bench` and `make test`.
# Both create .venv with Python 3.12 (PATH or pyenv) and install the project into it when needed.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.panda-bench-installed
SOURCES := pyproject.toml $(shell find panda_bench_sim panda_bench_controllers panda_bench_tasks panda_bench_analysis config urdf resource launch -type f -not -name '*.pyc' 2>/dev/null)
# Each study in a folder of its own: bags are never overwritten, so a second run must not reuse one.
OUT ?= results/$(shell date +%Y%m%d-%H%M%S)
PYTEST_ARGS ?=
# e.g. PERF_ARGS="--suite-duration 6" to time the suite with shorter runs (see test/perf/run_perf.py --help)
PERF_ARGS ?=

.PHONY: bench test perf leaderboard install clean

bench: $(STAMP)
	$(VENV)/bin/panda-bench suite --out $(OUT)

# Both cores (pytest-xdist), one test file per worker at a time: every test has its own domain and folders.
test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile $(PYTEST_ARGS)

perf: $(STAMP)
	$(PY) test/perf/run_perf.py $(PERF_ARGS)

# The fair leaderboard (config/leaderboards/fair.yaml, about an hour on 2 cores; rerun to continue an interrupted
# one), then published as docs/leaderboard.md with its figures.
LEADERBOARD_OUT ?= results/leaderboard-fair
leaderboard: $(STAMP)
	$(VENV)/bin/panda-bench leaderboard fair --out $(LEADERBOARD_OUT)
	cp $(LEADERBOARD_OUT)/leaderboard.md docs/leaderboard.md
	rm -rf docs/leaderboard_figures && cp -r $(LEADERBOARD_OUT)/leaderboard_figures docs/leaderboard_figures

install: $(STAMP)

$(PY):
	@py=$$(sh tools/python312.sh) || exit 1; echo "creating $(VENV) with $$py"; "$$py" -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# A regular (non-editable) install: pip's editable mode skips data files, and the ament index
# entries (share/ament_index, lib/<pkg>/<exe>) are data files. Re-run whenever a source changes.
$(STAMP): $(PY) $(SOURCES)
	$(PY) -m pip install --quiet ".[test]"
	@touch $@

clean:
	rm -rf $(VENV) build *.egg-info

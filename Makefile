# Two commands on a fresh machine:
#   make demo   set up .venv and run the tiny study on the simulated rig through snakemake
#   make test   set up .venv and run the test suite (what .ci/run calls)
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
CORES  ?= 2
# two test workers (pytest-xdist): the SLURM tests wait on the cluster while the other worker computes;
# tests that must not overlap share an xdist_group (tests/conftest.py: the shared study is built once)
PYTEST_ARGS ?= -m "not slow" -n 2 --dist loadgroup

# eegexp's bytecode, written here where PYTHONDONTWRITEBYTECODE=1 (as in many container images) keeps
# Python from writing it: every stage job and every Snakemake start would compile the package again
# (0.45 s of a 5.5 s report rebuild; bench/bench_report.py, a checkout without it in turns)
BYTECODE = $(BIN)/python -m compileall -q eegexp

.PHONY: setup demo test test-all lint docs dry-run bench constraints clean-results

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt scripts/system-deps.sh
	bash scripts/system-deps.sh
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first and pinned: these builds lie on the reference machine's disk; others download gigabytes
	$(BIN)/python -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

demo: setup
	$(BYTECODE)
	$(BIN)/snakemake --cores $(CORES) --config experiment=tiny
	@echo
	@echo "Done. Table 1 of the tiny study: results/tiny/report/table1.md (also .tex, .csv; figures in"
	@echo "results/tiny/report/figures/). Runs of the grid: results/tiny/runs/; calibration: results/tiny/calibration/;"
	@echo "a montage for EEG software (BIDS, .elc, .sfp, -dig.fif): results/tiny/localize/train/."

test: setup
	bash scripts/system-deps.sh browser slurm
	$(BIN)/lint-imports --no-cache
	$(BYTECODE)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-all: PYTEST_ARGS = -n 2 --dist loadgroup
test-all: test

lint: setup
	$(BIN)/ruff check eegexp tests bench scripts
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m eegexp.artifacts.docs --check
	$(BIN)/python scripts/check_history.py
	$(BIN)/snakemake --lint

# docs/artifacts.md's tables are written from eegexp/artifacts/
docs: setup
	$(BIN)/python -m eegexp.artifacts.docs

dry-run: setup
	$(BIN)/snakemake -n

bench: setup
	$(BIN)/python bench/bench_sim.py
	$(BIN)/snakemake --cores $(CORES) -q results/tiny/capture/train/frames.csv
	$(BIN)/python bench/bench_labels.py results/tiny/capture/train
	$(BIN)/python bench/bench_train.py
	$(BIN)/python bench/bench_infer.py
	$(BIN)/python bench/bench_annotate.py

# after a green test run: record the exact stack so a study can be re-run on it later
constraints:
	$(BIN)/python -m pip freeze --exclude-editable | grep -v '^eegexp' > constraints.txt

clean-results:
	rm -rf results/tiny

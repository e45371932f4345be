# TunnelPark — every target creates .venv and installs what it needs on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: all install demo test test-slow bench bench-coarse bench-full bench-full-paper bench-full-tpcap bench-full-compare bench-full-paper-form bench-lot bench-frames bench-cold prepare bench-env bench-env-highway bench-expert report lint format clean

all: test

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# torch first: the pinned CPU wheel satisfies SB3's `torch>=2.8` so nothing pulls a CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,ray,fast,tb]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m experiments.demo --out $(OUT)/demo --overwrite

test: $(STAMP)
	$(BIN)/python -m pytest -q; rc=$$?; if [ $$rc -eq 5 ]; then echo "no tests selected"; exit 0; fi; exit $$rc

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow; rc=$$?; if [ $$rc -eq 5 ]; then echo "no tests selected"; exit 0; fi; exit $$rc

bench: bench-coarse bench-full bench-lot bench-frames bench-cold bench-env bench-expert

bench-coarse: $(STAMP)
	$(BIN)/python -m experiments.benchmark $(CASES) --stage coarse --out $(OUT)/bench-coarse --overwrite

CASES := --cases planners/data/tpcap --cases planners/data/liom115

# the full planner: paper preset on all 135 cases, tpcap preset on TPCAP, the full-OCP
# comparison (Fig. 12's claim; ~10 min) and the paper's pure two-disc tunnel form
bench-full: bench-full-paper bench-full-tpcap bench-full-compare bench-full-paper-form

bench-full-paper: $(STAMP)
	$(BIN)/python -m experiments.benchmark $(CASES) --stage full --out $(OUT)/bench-full --overwrite

bench-full-tpcap: $(STAMP)
	$(BIN)/python -m experiments.benchmark --cases planners/data/tpcap --stage full --preset tpcap --out $(OUT)/bench-full-tpcap --overwrite

bench-full-compare: $(STAMP)
	$(BIN)/python -m experiments.benchmark $(CASES) --stage full --compare full-ocp --full-time-limit 30 --figures 2 --out $(OUT)/bench-full-compare --overwrite

bench-full-paper-form: $(STAMP)
	$(BIN)/python -m experiments.benchmark $(CASES) --stage full --form paper --figures 0 --out $(OUT)/bench-full-paper-form --overwrite

# the generated parking lots (planners/data/lot: 120 scenes, 20-100 parked cars each)
bench-lot: $(STAMP)
	$(BIN)/python -m experiments.benchmark --cases planners/data/lot --stage full --figures 0 --out $(OUT)/bench-lot --overwrite

# frame invariance: every public case as given and in 3 seeded rigid transforms
bench-frames: $(STAMP)
	$(BIN)/python -m experiments.benchmark $(CASES) --stage full --transforms 3 --transform-seed 0 --figures 0 --out $(OUT)/bench-frames --overwrite

# one-time machine set-up for fast plans: compile the OCP solvers the shipped cases solve into
# the on-disk cache (a C compiler needed; minutes, skipped once done) and write the bytecode
prepare: $(STAMP)
	$(BIN)/python -m planners prepare --jobs 2

# as a user meets it: one `python -m planners plan` process per case (after `prepare`), for
# every shipped case and for the public cases' 3 rigidly transformed copies (~5 min)
bench-cold: prepare
	$(BIN)/python -m experiments.benchmark $(CASES) --cases planners/data/lot --stage full --cold --figures 0 --out $(OUT)/bench-cold --overwrite
	$(BIN)/python -m experiments.benchmark $(CASES) --stage full --cold --transforms 3 --transform-seed 0 --figures 0 --out $(OUT)/bench-cold-frames --overwrite

bench-env: $(STAMP)
	$(BIN)/python -m experiments.bench_env

# highway-env is an optional extra: installed here, only for the side-by-side run.
bench-env-highway: $(STAMP)
	$(BIN)/pip install -q -e '.[highway]'
	$(BIN)/python -m experiments.bench_env --vs-highway

bench-expert: $(STAMP)
	$(BIN)/python -m experiments.bench_expert --episodes 50

# the generalisation report: planner vs the shipped policies (BC, DAgger; RL, RL fine-tuned and the
# generalist where shipped, else left out with a note) and random, 200 held-out episodes per family
# and difficulty, and every TPCAP / LIOM case once from its start
report: $(STAMP)
	$(BIN)/python -m experiments.report --out $(OUT)/report --episodes 200 --seed 0 --families perpendicular parallel angled cluttered lot --difficulties 0.5 0.9 --cases-sets tpcap liom --bc bc --dagger dagger --rl rl --rl-ft rl_ft --generalist generalist --generalist-shield generalist_shield --rl-curve rl --workers 2 --overwrite

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache .hypothesis

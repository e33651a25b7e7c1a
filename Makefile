# mvp: `make repro` runs the pipeline on the default profile, `make test` runs every test.
SHELL := /bin/bash
VENV := .venv
STAMP := $(VENV)/.installed
CGN_STAMP := $(VENV)/.installed-cgn
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
export MUJOCO_GL := egl
export PYOPENGL_PLATFORM := egl

.PHONY: setup setup-cgn repro paper ablations ablations-evaluate results results-seeds test test-fast lint bench lock upgrade-check

LOCK := requirements.lock

# set-up reruns whenever the lock (or the recipe) changes, so a stale .venv is never kept
$(STAMP): $(LOCK) pyproject.toml scripts/setup.sh
	./scripts/setup.sh

setup: $(STAMP)

# the optional Contact-GraspNet detector / quality function (requirements-cgn.lock; torch-cluster
# compiles from source, ~10 min on 2 cores); `make repro` on the default profile does not need it
$(CGN_STAMP): $(STAMP) requirements-cgn.lock scripts/setup_cgn.sh
	./scripts/setup_cgn.sh

setup-cgn: $(CGN_STAMP)

repro: $(STAMP)
	dvc repro

paper: $(STAMP)  ## the paper's profile (1500 views, 17k samples, 100 epochs, 1280x720)
	python scripts/profile_args.py profiles/paper.yaml | xargs -d '\n' dvc exp run

# the paper's ablations (Tables II-VII) on the `make results` protocol: each variant trained on the
# workspace's samples and run on the same results.trials paired trials per group (initial and
# MVPNet views, both detectors; 89 min on the 6000-sample default, session 22); the full model
# is `dvc repro train`'s.
# ABLATION_ARGS: e.g. --only mask_only, or --set train.epochs=4 for every variant
ABLATION_ARGS ?=

ablations: $(STAMP)  ## the paper's ablations (Tables II-VII) at power -> reports/ablations_results.md
	dvc repro train
	python scripts/ablations.py --protocol results --full-checkpoint models/mvpnet.pt $(ABLATION_ARGS)

# the earlier protocol: one dvc experiment per variant, the evaluate stage's 80 + 80 trials
# (antipodal only, no decluttering, a 4-view oracle) -> reports/ablations.md
ABLATION_EVALUATE_ARGS ?= --set 'evaluate.detectors=[antipodal]' --set evaluate.declutter_rounds=0 --set evaluate.oracle_views=4

ablations-evaluate: $(STAMP)  ## the ablations as dvc experiments on the evaluate stage's trials
	python scripts/ablations.py --protocol evaluate $(ABLATION_EVALUATE_ARGS)

# the evaluation at power (not a DVC stage): results.* paired trials per group on the cached model,
# optima and samples of the last `dvc repro` -> metrics/results.json, reports/results.md,
# plots/results/ (RESULTS_ARGS: e.g. --params profiles/... or --trials N)
RESULTS_ARGS ?=

results: $(CGN_STAMP)  ## the README's headline tables (400 trials per group: 29 min on an AVX-512 EPYC, session 49; 37 min on the AVX2 kind)
	mvp results --checkpoint models/mvpnet.pt --optima data/optima.json --samples data/samples.zarr --metrics metrics/results.json --report reports/results.md --plots plots/results $(RESULTS_ARGS)

# `make results`' network retrained with each of SEEDS (train.seed; the same samples) and run on
# the same trials (initial, optimized): the seed mean's gain and its shares of the label's and
# the oracle's gain, intervals over trials and seeds -> reports/seeds.md, metrics/seeds.json
# (about 9 min per seed at 400 trials per group on 2 cores, session 45; SEED_ARGS: e.g. --set train.epochs=4)
SEEDS ?= 1 2
SEED_ARGS ?=

results-seeds: $(STAMP)  ## make results over training seeds (after make results) -> reports/seeds.md
	python scripts/seed_results.py --seeds $(SEEDS) $(SEED_ARGS)

# every test, Contact-GraspNet's included (MVP_REQUIRE_CGN=1: its tests fail, not skip, without it)
test: $(CGN_STAMP)
	MVP_REQUIRE_CGN=1 pytest -q

test-fast: $(STAMP)  ## the inner loop: everything but the dvc pipeline tests
	pytest -q -m "not slow"

lint: $(STAMP)
	ruff check pipeline stages tests benchmarks scripts && ruff format --check pipeline stages tests benchmarks scripts

bench: $(STAMP)
	for b in benchmarks/*.py; do python $$b | tail -n 1; done

# The lock: exact versions and hashes of every transitive dependency for this kind of machine
# (Linux x86_64 with glibc 2.36 as on Debian 12, CPython 3.11; torch's CPU build from the machine's wheel folder).  Only this
# target changes it: existing pins are kept where pyproject.toml still allows them; UPGRADE=1
# takes the newest versions within pyproject's ranges.
FIND_LINKS ?= /opt/wheels
LOCK_ARGS = pyproject.toml scripts/lock-build.in --extra dev --generate-hashes \
	--python-version 3.11 --python-platform x86_64-manylinux_2_36 \
	--find-links $(FIND_LINKS) --no-emit-find-links --custom-compile-command 'make lock'

PLATFORM_ARGS = --python-version 3.11 --python-platform x86_64-manylinux_2_36 \
	--find-links $(FIND_LINKS) --no-emit-find-links --custom-compile-command 'make lock'

lock: $(STAMP)
	uv pip compile --quiet $(LOCK_ARGS) $(if $(UPGRADE),--upgrade) -o $(LOCK)
	python scripts/lock_cgn.py $(PLATFORM_ARGS)

# Meet the next release before users do: the newest versions within pyproject's ranges, in a
# scratch venv, with `make test-fast`'s tests; prints what would change against the lock.
upgrade-check: $(STAMP)
	python scripts/upgrade_check.py --find-links $(FIND_LINKS)

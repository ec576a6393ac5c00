# itmcd: every target sets up .venv itself on a fresh machine.
VENV  ?= .venv
PY    := $(VENV)/bin/python
ITMCD := $(VENV)/bin/itmcd
# what each target installs: the tool with HDF5 sources (demo), + matplotlib (experiments, pictures), + test tools
BASE  := $(VENV)/.stamp-base
PLOTS := $(VENV)/.stamp-plots
STAMP := $(VENV)/.stamp-test
SEED  ?= 0
OUT   ?= out

# Every experiment runs with the tool's defaults (the "recommended" preset: docs/choices.md); the faithful
# reproductions pass --preset paper, the ablations name what they add to it.
BS    := data/blocksort
MAP   := $(BS)/pool/mapping.yaml

.PHONY: setup test lint demo bench data clean reproduce-selection reproduce-seeds reproduce-sensitivity reproduce-pouring reproduce-pouring-faithful reproduce-pouring-ablation reproduce-pouring-fresh reproduce-pouring-method-seed pouring-heldout reproduce-real reproduce-real-handover reproduce-fresh reproduce-sametask reproduce-rollouts reproduce-rollouts-fresh

setup: $(STAMP)

$(VENV)/.stamp-venv:
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	touch $@

$(BASE): pyproject.toml $(VENV)/.stamp-venv
	$(PY) -m pip install -q -e '.[hdf5]'
	touch $@

$(PLOTS): pyproject.toml $(BASE)
	$(PY) -m pip install -q -e '.[hdf5,plots]'
	touch $@

$(STAMP): pyproject.toml $(VENV)/.stamp-venv
	$(PY) -m pip install -q -e '.[test]'
	touch $@ $(BASE) $(PLOTS)

lint: $(STAMP)
	$(VENV)/bin/ruff check itmcd_cli tests benchmarks data

# the tests on 2 worker processes (pytest-xdist): the CI machine's cores; about 40% less wall time than one
test: lint
	$(PY) -m pytest -n 2

# The main job on shipped data: the node-addition experiment (paper Fig. 6a) on recordings in data/.
demo: $(BASE)
	rm -rf $(OUT)/demo
	$(ITMCD) inspect data/sample/mcap/red_000.mcap
	$(ITMCD) ingest data/sample/mcap/red_000.mcap --mapping data/sample/mcap/mapping.yaml --out $(OUT)/demo/sample_mcap --quiet
	$(ITMCD) ingest data/sample/csv/red_000.csv --mapping data/sample/csv/mapping.yaml --out $(OUT)/demo/sample_csv --quiet
	$(ITMCD) inspect data/real/lift.hdf5#demo_1
	$(ITMCD) ingest data/real/lift.hdf5 --mapping data/real/lift.mapping.yaml --out $(OUT)/demo/real_lift --quiet
	$(ITMCD) ingest $(BS)/pool/*.mcap --mapping $(MAP) --out $(OUT)/demo/pool --quiet
	for c in red green blue; do \
	  $(ITMCD) ingest $(BS)/test_$$c/*.mcap --mapping $(MAP) --out $(OUT)/demo/test_$$c --quiet || exit 1; done
	for m in R RG RGB; do \
	  $(ITMCD) init --method user --demos $(OUT)/demo/pool --task $(BS)/tasks/$$m.yaml --name $$m \
	    --out $(OUT)/demo/models/$$m --no-refine || exit 1; done
	for c in red green blue; do echo; echo "== the $$c demo: which model explains it most simply?"; \
	  $(ITMCD) select --model $(OUT)/demo/models/R --model $(OUT)/demo/models/RG --model $(OUT)/demo/models/RGB \
	    --demos $(OUT)/demo/test_$$c --out $(OUT)/demo/select_$$c || exit 1; done
	$(ITMCD) export --model $(OUT)/demo/models/RGB/model.yaml --out $(OUT)/demo/export_RGB --format yaml,dot,svg
	@echo "outputs in $(OUT)/demo"

# The paper's three model-selection experiments (Fig. 6) for one seed, through the whole pipeline.
reproduce-selection: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.reproduce --seed $(SEED) --out results --jobs 2

# The Fig. 6 models (initial, selected, rejected) executed in the simulator, 20 episodes per model and scenario,
# and the selected ones tracked on 5 new demos per scenario (filtered phase vs offline Viterbi):
# results/rollouts.json, results/rollouts.md (models and episodes in $(OUT)/rollouts; < 10 min on 2 cores).
reproduce-rollouts: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.rollouts --seed $(SEED) --out results --work $(OUT)/rollouts --jobs 2

# The same on models and episodes not used while building the executor, each round run once after what it
# tests was committed: round 1 (model seed 1, episode seeds 1000-1019) -> results/rollouts-fresh.*; round 2
# (model seed 2, episodes 2000-2019, after the followed-goal initiation and the executor fixes) ->
# results/rollouts-fresh2.*; round 3 (model seed 3, episodes 3000-3019, after the held-out 'lost'
# calibration) -> results/rollouts-fresh3.*; round 4 (model seed 4, episodes 4000-4019, after correct kept the
# model's scales) -> results/rollouts-fresh4.*; round 5 (model seed 5, episodes 5000-5019, after the tracker
# kept the model's min_phase, docs/choices.md 23) -> results/rollouts-fresh5.*; round 6 (model seed 6, episodes
# 6000-6019, the same configuration: a second sample of it) -> results/rollouts-fresh6.*; round 7 (model seed 7,
# episodes 7000-7019, after policies joined the score, docs/choices.md 24) -> results/rollouts-fresh7.*; round 8
# (model seed 8, episodes 8000-8019, after demos were tracked with the scored emission, 25) -> rollouts-fresh8.*;
# round 9 (model seed 9, episodes 9000-9019, the same configuration: a second sample of it) -> rollouts-fresh9.*;
# round 10 (model seed 10, episodes 10000-10019, after `mod` refits its controllers, docs/choices.md 26) -> rollouts-fresh10.*;
# round 11 (model seed 11, episodes 11000-11019, the same configuration: a second sample of it) -> rollouts-fresh11.*;
# round 12 (model seed 12, episodes 12000-12019, after the `lost` margin became 500 nats, docs/choices.md 27) ->
# rollouts-fresh12.*; round 13 (model seed 13, episodes 13000-13019, after a fixed node that gains a parent refits
# its initiation, docs/choices.md 28) -> rollouts-fresh13.*; round 14 (model seed 14, episodes 14000-14019, after the
# choice among a parent's children is fitted on the hand-overs, docs/choices.md 29) -> rollouts-fresh14.*; round 15
# (model seed 15, episodes 15000-15019, the same configuration: a second sample of it); round 16 (model seed 16,
# episodes 16000-16019, the same configuration: a third sample of it); rounds 17, 18, 19 (model seeds 17-19,
# episodes 17000-17019 .. 19000-19019, after a goal's untracked context columns are tested at the model's level,
# docs/choices.md 30), registered together, each run once; round 20 (model seed 20, episodes 20000-20019, the same
# configuration: a fourth sample of it); rounds 21, 22, 23 (model seeds 21-23, episodes 21000-21019 .. 23000-23019,
# after the choice among a parent's children uses only the features its hand-overs tell apart, docs/choices.md
# 31), registered together, each run once; rounds 24, 25, 26 (model seeds 24-26, the same configuration with the
# initiation fit's overflow guard), registered together, each run once; rounds 27, 28 (model seeds 27-28, episodes
# 27000-27019, 28000-28019, the same configuration: further samples of it), registered together, each run once;
# rounds 29, 30, 31 (model seeds 29-31, with a corrected model choosing its successor as its segmentation hands
# over, a6ec39a; not kept after them: docs/results.md), registered together, each run once; round 32 (model seed
# 32, episodes 32000-32019, with a demo scored at its own pace, docs/choices.md 32), registered, run once; round
# 33 (model seed 33, episodes 33000-33019, the same configuration: a second sample of it), registered, run once;
# round 34 (model seed 34, episodes 34000-34019, with docs/choices.md 33, which one corrective demo leaves idle);
# round 35 (model seed 35, episodes 35000-35019, with docs/choices.md 34, idle there too: a further sample);
# round 36 (model seed 36, episodes 36000-36019, with docs/choices.md 35: one demo's learned transitions priced,
# a gained child's siblings refitted, the successor by initiation); rounds 37-40 (model seeds 37-40, episodes
# 37000-37019 .. 40000-40019, the same configuration: further samples of it, registered after round 36 was seen
# and before they were run, each run once); rounds 41-45 (model seeds 41-45, episodes 41000-41019 .. 45000-45019,
# with docs/choices.md 36: the acting node is left only when its own emission of a step is below the lost
# threshold), registered together, each run once; rounds 46-50 (model seeds 46-50, episodes 46000-46019 ..
# 50000-50019, the same configuration: further samples of it, registered after 41-45 were seen and before they
# were run, each run once); rounds 51-55 and 56-60 (model seeds 51-60, episodes 51000-51019 .. 60000-60019), the
# same configuration again, each five registered after the five before were seen and before they were run;
# rounds 61-65 (model seeds 61-65, episodes 61000-61019 .. 65000-65019), the same again (the fits' V, choice 37,
# changes no execution), registered together, each run once; rounds 66-70 (model seeds 66-70, episodes
# 66000-66019 .. 70000-70019), the same again, registered after 61-65 were seen, each run once; rounds 71-75
# (model seeds 71-75, episodes 71000-71019 .. 75000-75019), the same again, registered after 66-70 were seen;
# rounds 76-80 (model seeds 76-80, episodes 76000-76019 .. 80000-80019), the same again, registered after 71-75;
# rounds 81-83 (model seeds 81-83, episodes 81000-81019 .. 83000-83019), the same again, registered after 76-80;
# rounds 84-86 (model seeds 84-86, episodes 84000-84019 .. 86000-86019), the same again (skip_constants, choice
# 40, measured and kept off), registered after 81-83; rounds 87-91 (model seeds 87-91, episodes 87000-87019 ..
# 91000-91019), the executor's hand-over to a child with something to do (docs/choices.md 41), registered
# after 84-86 and the rule's measurement on the spent rounds 41-86, each run once; rounds 92-96 (model seeds
# 92-96, episodes 92000-92019 .. 96000-96019), the same again, registered after 87-91 were seen; rounds 97-101
# (model seeds 97-101, episodes 97000-97019 .. 101000-101019), the same again, registered after 92-96 were seen;
# rounds 102-106 (model seeds 102-106, episodes 102000-102019 .. 106000-106019), the same again, registered after
# 97-101 were seen.
RROUND ?= 102
reproduce-rollouts-fresh: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.rollouts --seed $(RROUND) --episode-seed $(RROUND)000 \
	    --label rollouts-fresh$(if $(filter 1,$(RROUND)),,$(RROUND)) --out results --work $(OUT)/rollouts-fresh$(RROUND) --jobs 2

# Seeds 0-4: results/seeds.md with every decision and margin.
reproduce-seeds: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.seeds --seeds 0 1 2 3 4 --out results/seeds --jobs 2

# Decisions for a range of covariance floors and classifier penalties: results/sensitivity/sensitivity.md
reproduce-sensitivity: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.seeds --sensitivity --seeds $(SEED) --out results/sensitivity --jobs 2

# Regenerate the shipped data (seeded; see data/README.md).
data: $(PLOTS)
	$(PY) data/make_example.py
	$(PY) data/make_samples.py

bench: $(STAMP)
	$(PY) benchmarks/run.py --out results/bench.json

# Paper §V-B on the simulated pouring domain: 25 datasets -> results/pouring.json (+ results/pouring/).
POUR_FLAGS ?= --max-new 2 --hyper tol=1e-4 --jobs 2 --seed $(SEED)
# The defaults (the recommended preset: minimum phase 1 s, anomaly margin 50 nats, dynamics ridge 0.01,
# --penalty refit, --criterion mixed); every rule's counts are printed too.
DATA_SEED ?= 0
reproduce-pouring: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.pouring --out results --work $(OUT)/pouring$(if $(filter 0,$(DATA_SEED)),,-ds$(DATA_SEED)) \
		--label pouring --data-seed $(DATA_SEED) $(POUR_FLAGS)

# The improvements one at a time, and the variants tried (results/pouring-ablation/<label>.json; ~4 min each).
ABL := $(PY) -m itmcd_cli.experiments.pouring --out results/pouring-ablation --work $(OUT)/pouring $(POUR_FLAGS) \
	--preset paper --penalty refit
reproduce-pouring-ablation: $(PLOTS)
	$(ABL) --label refit
	$(ABL) --label min_phase0.5 --hyper min_phase=0.5
	$(ABL) --label min_phase0.5+margin --hyper min_phase=0.5 --hyper anomaly_margin=50
	$(ABL) --label min_phase0.5+margin+ridge --hyper min_phase=0.5 --hyper anomaly_margin=50 --hyper ridge=0.01
	$(ABL) --label min_phase0.5+margin+ridge+offset --hyper min_phase=0.5 --hyper anomaly_margin=50 \
		--hyper ridge=0.01 --hyper offset=true
	$(ABL) --label offset+min_phase0.5 --hyper min_phase=0.5 --hyper ridge=0.01 --hyper offset=true

# Other demo sets (simulator seed 1, or FRESH_SEED): results/pouring-fresh[-seedN]/<label>.json. Seeds 1 and 2
# were seen while choosing the method (README, "Results: pouring"); seed 3 was run once, after every choice.
FRESH_SEED ?= 1
FRESH_DIR := results/pouring-fresh$(if $(filter 1,$(FRESH_SEED)),,-seed$(FRESH_SEED))
FRESH := $(PY) -m itmcd_cli.experiments.pouring --out $(FRESH_DIR) --work $(OUT)/pouring-ds$(FRESH_SEED) \
	--data-seed $(FRESH_SEED) $(POUR_FLAGS)
reproduce-pouring-fresh: $(PLOTS)
	$(FRESH) --label improved
	$(FRESH) --label min_phase0.5+margin+ridge --preset paper --penalty refit --hyper min_phase=0.5 \
		--hyper anomaly_margin=50 --hyper ridge=0.01
	$(FRESH) --label refit --preset paper --penalty refit

# The project's configuration with another method seed (GMM init, new-node init) on the development demos.
METHOD_SEED ?= 1
reproduce-pouring-method-seed: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.pouring --out results/pouring-method-seed$(METHOD_SEED) --work $(OUT)/pouring --label improved \
		$(POUR_FLAGS) --seed $(METHOD_SEED)

# Leave-one-demo-out likelihood of the initial model (initial demos only) for candidate ridges
# (the paper's settings with min_phase 1 s; the margin plays no part in the initial model).
pouring-heldout: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.pouring --out results --work $(OUT)/pouring --label pouring $(POUR_FLAGS) \
		--preset paper --hyper min_phase=1.0 --heldout '{}' --heldout '{"ridge": 0.001}' --heldout '{"ridge": 0.01}' --heldout '{"ridge": 0.1}' \
		--heldout '{"ridge": 1.0}' --heldout '{"ridge": 0.01, "offset": true}'

# The paper's method exactly (--preset paper: its hyper-parameters, AIC, k of eq. 12).
reproduce-pouring-faithful: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.pouring --out results --work $(OUT)/pouring --label pouring-faithful $(POUR_FLAGS) \
		--preset paper

# ITMCD on the real robosuite demos in data/real/ (rules pre-registered in itmcd_cli/experiments/real.py):
# lift segmentation, leave-one-out growth and missing sub-task, handover segmentation -> results/real.json,
# results/real.md, results/real/ (< 10 min on 2 cores).
reproduce-real: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.real --out results --work $(OUT)/real --jobs 2

# The handover leave-one-out and missing sub-task parts (long: 7 demos of 2,775 steps in all, 27 dimensions).
reproduce-real-handover: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.real --out results --work $(OUT)/real --jobs 2 --label real-handover \
		--parts handover:no_growth handover:missing_subtask

# Same task by another operator vs. a new sub-task on the pushing domain (itmcd sim push), with the defaults:
# how often correct + select grows the FSA -> results/sametask.json, results/sametask.md (~1 min per seed).
reproduce-sametask: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.sametask --seeds 0 1 2 3 4 5 6 7 8 9 --out results --work $(OUT)/sametask --jobs 2

# The pre-registered evaluation on fresh data (itmcd_cli/experiments/fresh.py, with the defaults). Round 1 (Fig. 6
# seeds 10-19, pouring data seeds 4-6, push cases 100-109, the real demos) was run once -> results/fresh.json;
# round 2 (seeds 20-29, 7-9, 110-119), registered after the floor fix that followed it -> results/fresh2.json;
# round 3 (seeds 30-39, 10-12, 120-129), registered after the refit price and initiation changes -> fresh3.json;
# round 4 (seeds 40-49, 13-15, 130-139), the defaults after round 3's revert, unchanged since -> fresh4.json;
# round 5 (seeds 50-59, 16-18, 140-149), after correct kept the model's scales (docs/choices.md 22) -> fresh5.json;
# round 6 (seeds 60-69, 19-21, 150-159), the same defaults, each miss with what its candidates could give -> fresh6.json;
# round 7 (seeds 70-79, 22-24, 160-169), after policies joined the score (docs/choices.md 24) -> fresh7.json;
# round 8 (seeds 80-89, 25-27, 170-179), the same selection configuration: a second sample of it -> fresh8.json;
# round 9 (seeds 90-99, 28-30, 180-189), after a fixed node that gains a parent refits its initiation (choices 28)
# -> fresh9.json; round 10 (seeds 100-109, 31-33, 190-199), after the children's initiations are fitted on the
# hand-overs (choices 29) -> fresh10.json; round 11 (seeds 110-119, 34-36, 200-209), the same configuration;
# round 12 (seeds 120-129, 37-39, 210-219), the same method, the pouring classifier's chain may enter the
# original's start nodes (docs/results.md, round 12); round 13 (seeds 130-139, 40-42, 220-229), the same
# selection configuration (a goal's context columns, docs/choices.md 30, change only the executed controllers);
# round 14 (seeds 140-149, 43-45, 230-239), after the choice among children by the hand-overs' features (31);
# round 15 (seeds 150-159, 46-48, 240-249), the same with the initiation fit's overflow guard; round 16 (seeds
# 160-169, 49-51, 250-259), the same configuration: a second sample of it; round 17 (seeds 170-179, 52-54,
# 260-269), with a demo scored at its own pace (docs/choices.md 32); round 18 (seeds 180-189, 55-57, 270-279),
# the same configuration: a second sample of it; round 19 (seeds 190-199, 58-60, 280-289), with a transition only
# one of several corrective demos takes paying for itself (docs/choices.md 33); round 20 (seeds 200-209, 61-63,
# 290-299), with every transition several corrective demos learn paying for itself (docs/choices.md 34); round 21
# (seeds 210-219, 64-66, 300-309), with docs/choices.md 35 (one corrective demo's transitions priced too); round 22
# (seeds 220-229, 67-69, 310-319), the same selection configuration (36 changes execution only): a further sample;
# rounds 23, 24, 25 (seeds 230-259, 70-78, 320-349, ten / three / ten a round), the same configuration again,
# each registered after the round before was seen; round 26 (seeds 260-269, 79-81, 350-359), the same
# selection configuration with select's extrapolation warning (docs/choices.md 37: no score changes), registered
# to count, on fresh data, the misses and hits it flags (threshold 0.15, chosen on spent seeds 170-189); round 27
# (seeds 270-279, 82-84, 360-369), the same again, registered after round 26 was seen; round 28 (seeds 280-289,
# 85-87, 370-379), the same again (score_heading, docs/choices.md 38, measured on spent data and not the default),
# registered after round 27 was seen; round 29 (seeds 290-299, 88-90, 380-389), the same again (score_heading
# measured on the rest of the spent data and kept off), registered after round 28 was seen; round 30 (seeds
# 300-309, 91-93, 390-399), the same again (prior_keeps_fsa, docs/choices.md 39, measured and kept off),
# registered after round 29 was seen; round 31 (seeds 310-319, 94-96, 400-409), the same again
# (skip_constants, docs/choices.md 40, measured and kept off), registered after round 30 was seen; round 32
# (seeds 320-329, 97-99, 410-419), the same selection configuration (the distance channels out of the emission
# measured and not kept; the executor's choice 41 changes no selection), registered after round 31 was seen;
# round 33 (seeds 330-339, 100-102, 420-429), the same again (EM from an RB start measured, nothing
# built), registered after round 32 was seen; round 34 (seeds 340-349, 103-105, 430-439), the same again,
# registered after round 33 was seen.
ROUND ?= 34
reproduce-fresh: $(PLOTS)
	$(PY) -m itmcd_cli.experiments.fresh --round $(ROUND) --out results --work $(OUT)/fresh$(ROUND) --jobs 2

clean:
	rm -rf $(OUT) .pytest_cache

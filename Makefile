# jaxpre make targets. Everything runs inside .venv, created by `make install`.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
ENV     ?= halfcheetah
GAME    ?= breakout
BACKEND ?= mjx
OUTDIR  ?= runs

.PHONY: install test lint format quickstart summary demos demos-all demos-atari acer-paper bench \
        bench-ddpg bench-acer bench-acer-layout bench-sweep bench-eval bench-gate bench-physics bench-peers faithfulness sweep-paper fig2 \
        fig2-ablations fig2-plot fig2-cpu fig2-cpu-300k fig2-cpu-1m fig3 fig3-cpu fig3-plot methods methods-cpu cacer cacer-cpu clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

# TEST_WORKERS processes, each given whole files (a file's module fixtures are built once);
# the suite spends its time in XLA compiles, which use about 1.3 of 2 cores in one process.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check jaxpre tests experiments
	$(BIN)/ruff format --check jaxpre tests experiments

format: $(STAMP)
	$(BIN)/ruff format jaxpre tests experiments
	$(BIN)/ruff check --fix jaxpre tests experiments

# The project's main job: DDPG with and without pretraining on halfcheetah, minutes on a CPU.
quickstart: $(STAMP)
	$(BIN)/python experiments/quickstart.py $(OUTDIR)/quickstart

# Expert policy and demonstrations for one MuJoCo task, from scratch. On a GPU the wide
# preset (1024 envs); EXPERT_PRESET=quickstart trains on a CPU (16 envs, (64, 64) nets, a
# few minutes per 100k steps), as the shipped experts were.
EXPERT_PRESET ?= gpu-wide
EXPERT_STEPS ?= 600000
demos: $(STAMP)
ifeq ($(EXPERT_PRESET),gpu-wide)
	$(BIN)/python experiments/gpu_ddpg.py experts $(ENV)
	$(BIN)/python experiments/gpu_ddpg.py demos $(ENV) 10 1000
else
	$(BIN)/jaxpre demos expert --env $(ENV) --preset $(EXPERT_PRESET) --total-sim-steps $(EXPERT_STEPS) --run-dir $(OUTDIR)/expert-$(ENV) --no-resume
	$(BIN)/jaxpre demos collect --policy data/experts/$(ENV) --episodes 10
endif

demos-all:
	$(MAKE) demos ENV=halfcheetah
	$(MAKE) demos ENV=hopper
	$(MAKE) demos ENV=walker2d

# ACER expert for one game and its demonstrations (uint8 frames); ACER_PRESET=authors
# trains it, and so records them, in the authors' env settings.
ACER_PRESET ?= paper
demos-atari: $(STAMP)
	$(BIN)/jaxpre train acer --game $(GAME) --preset $(ACER_PRESET) --pretrain-updates 0 --run-dir $(OUTDIR)/acer-expert-$(GAME) --save-policy data/experts/$(GAME)
	$(BIN)/jaxpre demos atari --policy data/experts/$(GAME) --episodes 10 --out data/demos/$(GAME).npz

# The paper's ACER comparison on one game: baseline and pretrained.
acer-paper: $(STAMP)
	$(BIN)/jaxpre train acer --game $(GAME) --run-dir $(OUTDIR)/acer-$(GAME)
	$(BIN)/jaxpre train acer --game $(GAME) --demos data/demos/$(GAME).npz --run-dir $(OUTDIR)/acer-$(GAME)-demos

# The paper's DDPG comparison as one vmapped sweep: lambda_Q = lambda_pi = 1 with 30,000
# pretraining updates against the baseline, over seeds, on one MuJoCo task.
SEEDS ?= 8
sweep-paper: $(STAMP)
	$(BIN)/jaxpre sweep ddpg --env $(ENV) --preset gpu --demos data/demos/$(ENV).npz --seeds $(SEEDS) \
	  --grid pretrain_updates=0,30000 --out $(OUTDIR)/sweep-paper-$(ENV)

# The paper's Figure 2 (GPU): per task one vmapped sweep of baseline DDPG against the paper's
# pretraining (30,000 updates), 8 seeds each, 1M simulation steps, 'gpu' preset, into
# results/fig2/<task>/; a finished task is skipped. TASKS=hopper,walker2d picks tasks.
# Without .venv (a bare GPU machine): python experiments/fig2.py run --scale gpu --tasks ...
TASKS ?= halfcheetah,hopper,walker2d
fig2: $(STAMP)
	$(BIN)/python experiments/fig2.py run --scale gpu --tasks $(TASKS)

# The halfcheetah ablations (hinge only, policy term only, printed sign, plain-mean X,
# 10k/30k/100k pretraining updates), 4 seeds each, one program, into results/fig2/ablations/.
fig2-ablations: $(STAMP)
	$(BIN)/python experiments/fig2.py run --scale gpu --ablations

# Redraw the figures and the docs/RESULTS.md tables from the committed curves (any machine).
FIG2_ROOTS ?= results/fig2 results/fig2-cpu results/fig2-cpu-300k results/fig2-cpu-1m
fig2-plot: $(STAMP)
	$(BIN)/python experiments/fig2.py plot --root $(FIG2_ROOTS)

# The CPU version of Figure 2 for one task: quickstart scale (16 envs, 8 updates per step,
# (64, 64) networks), the paper's 30,000 pretraining updates, 8 seeds per arm, 120k
# simulation steps, into results/fig2-cpu/ENV/. On a busy 2-core CPU `python
# experiments/fig2.py time --scale cpu` projected 2 hours for halfcheetah (96 s per chunk of
# 2,000 steps x 16 runs, 95 s per evaluation, 267 s compiling).
fig2-cpu: $(STAMP)
	$(BIN)/python experiments/fig2.py run --scale cpu --tasks $(ENV)

# The same, 300k simulation steps on the 'fast' physics, into results/fig2-cpu-300k/ENV/
# (hopper: 30 minutes on the 2-core CPU).
fig2-cpu-300k: $(STAMP)
	$(BIN)/python experiments/fig2.py run --scale cpu-300k --tasks $(ENV)

# The same to the paper's 1M simulation steps, into results/fig2-cpu-1m/ENV/ (about 3 hours
# a task on the 2-core CPU; run again, it resumes from its last checkpoint, 50k steps apart).
fig2-cpu-1m: $(STAMP)
	$(BIN)/python experiments/fig2.py run --scale cpu-1m --tasks $(ENV)

# The demonstration methods side by side (README "Demonstration methods"), GPU: per task one
# vmapped sweep of none, zhang-ma, bc, qfilter, qfilter-pretrain, ddpgfd and rlpd, 8 seeds
# each, 1M simulation steps, 'gpu' preset, halfcheetah and hopper, into results/methods/;
# resumes from the sweep checkpoint, skips a finished task. No tyro needed:
# python experiments/methods.py run --scale gpu
methods: $(STAMP)
	$(BIN)/python experiments/methods.py run --scale gpu

# The CPU version: halfcheetah and hopper (about 70 min each), 4 seeds per method, 60k
# simulation steps, quickstart preset (2,000 pretraining updates), into
# results/methods-cpu/ (projection: see the README).
methods-cpu: $(STAMP)
	$(BIN)/python experiments/methods.py run --scale cpu

# Continuous ACER with and without pretraining (experiments/cacer_compare.py), per task
# one vmapped sweep of both arms x seeds, resumable. GPU: halfcheetah and hopper, 4 seeds,
# 1M steps, into results/acer-continuous/gpu/. CPU: halfcheetah, 5 seeds, 120k steps
# (40 min on one core).
cacer: $(STAMP)
	$(BIN)/python experiments/cacer_compare.py run --scale gpu

cacer-cpu: $(STAMP)
	$(BIN)/python experiments/cacer_compare.py run --scale cpu

# The paper's Figure 3: ACER with and without pretraining, one run per game, arm and seed
# (experiments/fig3.py; resumable: rerun the same command). GPU: the five games (each needs
# data/demos/GAME.npz, `make demos-atari GAME=...`), 3 seeds, 5M frames per run. CPU:
# Breakout, 5 seeds, 300k frames (a baseline run: 28 min on 2 cores shared with a test
# run; results/README.md). ACER_PRESET=authors: the authors' settings, into
# results/fig3-authors. FIG3_SCALE=gpu-2.5m: half the frames (a wave of six runs in about
# 5 minutes on an H100), into results/fig3-2.5m. fig3-plot redraws
# results/fig3*/fig3.png and the docs/RESULTS.md tables from the committed logs.
GAMES ?= airraid,breakout,carnival,crazyclimber,gopher
FIG3_SCALE ?= gpu
fig3: $(STAMP)
	$(BIN)/python experiments/fig3.py run --scale $(FIG3_SCALE) --games $(GAMES) --preset $(ACER_PRESET)

fig3-cpu: $(STAMP)
	$(BIN)/python experiments/fig3.py run --scale cpu

FIG3_ROOTS ?= results/fig3 results/fig3-2.5m results/fig3-cpu
fig3-plot: $(STAMP)
	$(BIN)/python experiments/fig3.py plot $(FIG3_ROOTS)

# Every GPU comparison in one figure: results/summary.png (and the table, printed)
summary: $(STAMP)
	$(BIN)/python experiments/summary.py

# Benchmarks (GPU): numbers go to results/bench/.
bench: bench-ddpg bench-sweep bench-acer bench-eval

bench-ddpg: $(STAMP)
	$(BIN)/python experiments/bench_ddpg.py

bench-sweep: $(STAMP)
	$(BIN)/python experiments/bench_sweep.py

# A 200k-step halfcheetah run ('gpu' preset) with an evaluation every 10k steps: folded
# into training, separate, and none.
bench-eval: $(STAMP)
	$(BIN)/python experiments/bench_eval.py

# What pretraining costs in Figure 2's program: past pretraining gated against ungated, and
# pretraining chunks with the batched passes against a pass per term (README "Pretraining");
# JSON to results/bench/gate-CARD.json.
bench-gate: $(STAMP)
	$(BIN)/python experiments/bench_gate.py --scale gpu --seeds 8 --reps 3 --separate-passes

# The physics settings (brax, fast, warp) side by side: env-only and DDPG steps/s at 128, 1024
# and 4096 envs, with the solver's share of a step; JSON to results/bench/physics-CARD.json.
# warp needs `pip install -e '.[warp]'` and a CUDA GPU (its rows record the error otherwise).
PHYSICS_ARGS ?=
bench-physics: $(STAMP)
	$(BIN)/python experiments/bench_physics.py $(PHYSICS_ARGS)

# jaxpre DDPG against the peers a user would pick instead (rejax TD3, Brax SAC) and the
# physical floors, matched settings, at 128 and 1024 envs (CPU: 16); JSON to
# results/bench/peers-CARD.json. The peers need `pip install -e '.[bench]'` (a peer that is
# missing gets a "not installed" row). PEERS_ARGS="--physics brax --max-minutes 50" etc.
PEERS_ARGS ?=
bench-peers: $(STAMP)
	$(BIN)/python experiments/bench_peers.py $(PEERS_ARGS)

# MuJoCo C, brax and the physics settings against each other (CPU is fine, ~10 minutes).
faithfulness: $(STAMP)
	$(BIN)/python experiments/faithfulness.py --candidates brax,fast,fast-iter,fast-ls,1/1

bench-acer: $(STAMP)
	$(BIN)/python experiments/bench_acer.py --num-envs 16,32 --iterations 50

# Several ACER runs on one machine at once (one process each): aggregate frames/s against
# raw ALE, for choosing `experiments/fig3.py run --jobs N`.
bench-acer-layout: $(STAMP)
	$(BIN)/python experiments/bench_acer.py --processes 1,2,4,8 --num-envs 16 --modes raw,fused

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

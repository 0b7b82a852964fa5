#!/usr/bin/env bash
# Re-make docs/results.md (launch/write_results.py) from every run it reports: a run's directory
# under runs/ where this checkout has it, else the summaries write_results.py kept of it in
# docs/results/runs/<tag>/ (so a new checkout, which has no runs/, can re-make the document).
# Add a run: train / evaluate / grid it into runs/<name>, then add an --also line below.
# Benchmarks: their markdown tables in runs/bench_*.md (the commands are in docs/results.md).
set -euo pipefail
cd "$(dirname "$0")/.."
pick() {  # pick RUN_NAME TAG: the run directory, or its kept summaries
  if [ -f "runs/$1/config.json" ]; then echo "runs/$1"; else echo "docs/results/runs/$2"; fi
}
pick_root() {  # pick_root ROOT: a launch/ablation.py root, or its kept summaries
  if [ -f "runs/$1/table.json" ]; then echo "runs/$1"; else echo "docs/results/runs/$1"; fi
}
bench() {  # bench FILE: a benchmark's table, or its kept copy ('' where neither exists)
  if [ -f "runs/$1" ]; then echo "runs/$1"; elif [ -f "docs/results/runs/$1" ]; then
    echo "docs/results/runs/$1"; fi
}
# the long CPU run (runs/long_p3: P3 at the `long` scale) once it has been evaluated
long=()
if [ -f runs/long_p3/eval/eval.json ]; then long=(--long=runs/long_p3)
elif [ -f docs/results/runs/long/config.json ]; then long=(--long=docs/results/runs/long); fi
python launch/write_results.py --quickstart="$(pick qs14 quickstart)" "${long[@]}" \
  --quickstart_title="Quickstart recipe with pushes (the README main command's recipe since pushes became the CPU scales' default), seed 2 (run qs14: --config.seed=2 --config.env.push.interval_s=10 --config.env.push.max_vel_xy=1.0)" \
  --also "qs18=The README main command as typed, on a fresh clone at commit 4511c59 (seed 0, the default recipe; readme_command_s: the whole command, venv and pip install from local wheels included, 2 cores; a short test run shared the cores for ~3 min of the training)=$(pick qs18 qs18)" \
  --also "qs19=The README main command as typed at 3.6M env steps, on a fresh clone at commit 959ecc8 (seed 0, the default recipe; readme_command_s: the whole command, venv and pip install from the pip cache included, 2 cores, nothing else running; grid: bench/robustness.py, 28 cells)=$(pick qs19 qs19)" \
  --also "qs_s0=Quickstart without pushes (the README main command before that), seed 0: the command and seed of the archived qs7=$(pick qs_s0 qs_s0)" \
  --also "qs13=Quickstart without pushes, seed 1 (--config.seed=1)=$(pick qs13 qs13)" \
  --also "qs15=Quickstart recipe with the linear tracking weight doubled (run qs15: qs14's seed 2 and pushes, --config.env.rewards.scales.tracking_lin_vel=6.0; one seed, not adopted)=$(pick qs15 qs15)" \
  --also "qs17=Quickstart recipe with the joints' dry friction as implicit damping in training (run qs17: qs14's seed 2 and pushes, --config.env.frictionloss_model=damping; evaluated in MuJoCo C, whose model has the friction-loss rows; one seed, not adopted)=$(pick qs17 qs17)" \
  --ablation "Quickstart recipe, two more seeds (one program: --config.seed=3 --config.num_seeds=2), the joints' dry friction as MJX's friction-loss rows in training=$(pick_root fric_rows)" \
  --ablation "The same two seeds with the dry friction as implicit damping in training (--override=env.frictionloss_model=damping)=$(pick_root fric_damp)" \
  --ablation "The same two seeds with damping and walk-these-ways' reward structure: the ji22 product and the gait score as a cost (--override=env.rewards.only_positive=False --override=env.rewards.negative_sigma=0.02 --override=env.rewards.scales.feet_phase=0.0 --override=env.rewards.scales.feet_phase_error=-4.0; not adopted)=$(pick_root ji22_damp)" \
  --ablation "The same two seeds as fric_rows (the default recipe) with HACL's sampling weights half uniform over the open bins (--override=curriculum.hacl.uniform_mix=0.5)=$(pick_root mix05)" \
  --ablation "The same two seeds as fric_rows (the default recipe) with a new command every 10 s, each command segment a curriculum event (--override=env.command.resample_s=10.0: walk-these-ways' resampling_time; not adopted)=$(pick_root resample10)" \
  --ablation "The same two seeds as fric_rows (the default recipe) with HACL's initial vx box [0, 2.1] m/s, 1.5 m/s inside it (--override=curriculum.vx_init=(0.0, 2.1); not adopted)=$(pick_root vxinit21)" \
  --ablation "The same two seeds as fric_rows (the default recipe) with HACL's frontier opening a bin's neighbours at a predicted linear tracking reward of 0.7 instead of 0.8 (--override=curriculum.hacl.lin_threshold=0.7)=$(pick_root lin07)" \
  --ablation "The same two seeds as fric_rows (the default recipe) with 3.6M env steps instead of 3.0M (--total_env_steps=3600000: the budget the README command's 30 min leaves room for)=$(pick_root qs36)" \
  --ablation "The same two seeds at 3.6M env steps (qs36's recipe) with a push every 5 s instead of every 10 s (--override=env.push.interval_s=5.0; not adopted)=$(pick_root push5)" \
  --ablation "The same two seeds at 3.6M env steps (qs36's recipe) with the fine tracking terms (--override=env.rewards.scales.tracking_lin_vel_fine=1.0 --override=env.rewards.scales.tracking_ang_vel_fine=1.0: the paper's tracking kernels again at sigma 0.02; not adopted)=$(pick_root fine)" \
  --ablation "The same two seeds at 3.6M env steps (qs36's recipe) with a quarter of the episodes on undamped joints and armature down to 0.2x (--override=env.factors.damping_zero_prob=0.25 --override=env.factors.armature=(0.2, 2.5); 45 min of training, the cores shared with runs/long_dz; not adopted)=$(pick_root qs_dz)" \
  --ablation "The same two seeds at 3.6M env steps (qs36's recipe) with qs_dz's undamped joints and 4x legged_gym's joint-acceleration penalty (--override=env.factors.damping_zero_prob=0.25 --override=env.factors.armature=(0.2, 2.5) --override=env.rewards.scales.dof_acc=-1e-6; 45 min of training, the cores shared with runs/long_dz for half of it; not adopted: it does not walk)=$(pick_root qs_dzacc)" \
  --ablation "The same two seeds at 3.6M env steps (qs36's recipe) with a first-order low-pass on the actions (--override=env.action_filter=0.3; 56 min of training, the cores shared with runs/long_f03; not adopted: it does not reach the commanded speeds)=$(pick_root qs_f03)" \
  --ablation "The same two seeds at 3.6M env steps (qs36's recipe) with 10 % stand-still episodes (--override=env.command.zero_prob=0.1: the long scale's default; 38 min of training, the cores shared with runs/long_dz; not adopted at the quickstart)=$(pick_root qs_zero)" \
  --ablation "The long scale on today's code (python launch/ablation.py --root=runs/long2 --variants=p3 --scale=long --seed=0 --num_seeds=1 --eval_backend=mujoco --grid_cells=<the 28 cells> --eval_latencies=0.01,0.02: P3, 512 envs, 16M env steps, one seed; 49 min of training on session 30's 2 cores)=$(pick_root long2)" \
  --ablation "The long scale with the fine tracking terms (long2's command and key, --override=env.rewards.scales.tracking_lin_vel_fine=1.0 --override=env.rewards.scales.tracking_ang_vel_fine=1.0; 97 min of training, the cores shared with other runs for most of it; not adopted)=$(pick_root long_fine)" \
  --ablation "The long scale with 10 % stand-still episodes (long2's command and key, --override=env.command.zero_prob=0.1, now the long scale's default; 106 min of training, the cores shared with runs/long_body)=$(pick_root long_zero)" \
  --ablation "The long scale with the body factors (long2's command and key, --override=env.factors.trunk_inertia=(0.8, 1.25) --override=env.factors.leg_inertia=(0.5, 2.0) --override=env.factors.leg_com=(-0.04, 0.04) --override=env.factors.default_pose=(-0.2, 0.2): the body the morph vector does not describe; 108 min of training, the cores shared with runs/long_zero; not adopted)=$(pick_root long_body)" \
  --ablation "The long scale with a first-order low-pass on the actions (long_zero's command and key, --override=env.action_filter=0.3: 0.3 x the new action + 0.7 x the last applied one, in training, sim2sim, the grid and the deploy bundle alike; 109 min of training, the cores shared with runs/qs_f03 and a CI run; not adopted: Mini Cheetah falls at every walking command)=$(pick_root long_f03)" \
  --ablation "The long scale with a quarter of the episodes on undamped joints and armature down to 0.2x (long_zero's command and key, --override=env.factors.damping_zero_prob=0.25 --override=env.factors.armature=(0.2, 2.5): Mini Cheetah's joint regime; 95 min of training, the cores shared with the quickstart runs qs_zero, qs_dz, qs_dzacc; not adopted)=$(pick_root long_dz)" \
  --ablation "P4 (state + morph + ctrl inputs) on the default recipe, the fric_rows seeds (3a / 3b: one num_seeds=2 program); the grids with the deployment cells=$(pick_root p4_rows)" \
  --compare "Recipes over seeds: the quickstart recipe with the dry friction as rows or as damping in training, with walk-these-ways' reward structure, with HACL's weights half uniform, the default recipe as P4 (morph + ctrl inputs), with a new command every 10 s (resample10), with HACL's initial vx box [0, 2.1] (vxinit21), with HACL's frontier threshold 0.7 (lin07), with 3.6M env steps (qs36, and qs19: the README command at 959ecc8, seed 0; seed 2: runs qs14 / qs17; seed 0: qs18, the README command at 4511c59; seeds 3a / 3b: one num_seeds=2 program each, the same keys in every recipe; and qs36 with a push every 5 s, push5, with the fine tracking terms, fine, with 10 % stand-still episodes, qs_zero, with a quarter of the episodes on undamped joints, qs_dz, with that and 4x the joint-acceleration penalty, qs_dzacc, and with the action low-pass at 0.3, qs_f03)=rows:$(pick qs14 quickstart),rows:$(pick qs18 qs18),rows:$(pick_root fric_rows)/p3#0,rows:$(pick_root fric_rows)/p3#1,damping:$(pick qs17 qs17),damping:$(pick_root fric_damp)/p3#0,damping:$(pick_root fric_damp)/p3#1,ji22:$(pick_root ji22_damp)/p3#0,ji22:$(pick_root ji22_damp)/p3#1,rows+mix0.5:$(pick_root mix05)/p3#0,rows+mix0.5:$(pick_root mix05)/p3#1,rows P4:$(pick_root p4_rows)/p4#0,rows P4:$(pick_root p4_rows)/p4#1,rows+resample10:$(pick_root resample10)/p3#0,rows+resample10:$(pick_root resample10)/p3#1,rows+vxinit2.1:$(pick_root vxinit21)/p3#0,rows+vxinit2.1:$(pick_root vxinit21)/p3#1,rows+lin0.7:$(pick_root lin07)/p3#0,rows+lin0.7:$(pick_root lin07)/p3#1,rows 3.6M:$(pick qs19 qs19),rows 3.6M:$(pick_root qs36)/p3#0,rows 3.6M:$(pick_root qs36)/p3#1,rows 3.6M+push5s:$(pick_root push5)/p3#0,rows 3.6M+push5s:$(pick_root push5)/p3#1,rows 3.6M+fine:$(pick_root fine)/p3#0,rows 3.6M+fine:$(pick_root fine)/p3#1,rows 3.6M+zero0.1:$(pick_root qs_zero)/p3#0,rows 3.6M+zero0.1:$(pick_root qs_zero)/p3#1,rows 3.6M+undamped0.25:$(pick_root qs_dz)/p3#0,rows 3.6M+undamped0.25:$(pick_root qs_dz)/p3#1,rows 3.6M+undamped0.25+acc4x:$(pick_root qs_dzacc)/p3#0,rows 3.6M+undamped0.25+acc4x:$(pick_root qs_dzacc)/p3#1,rows 3.6M+filter0.3:$(pick_root qs_f03)/p3#0,rows 3.6M+filter0.3:$(pick_root qs_f03)/p3#1" \
  --ablation "Ablation on the fixed code, quickstart scale without pushes (the recipe it was begun with), 2 seeds per variant=$(pick_root ablation2)" \
  --ablation "P0 against P3 on the paper preset (Table 1's ranges as written, --override=env.morph_preset=paper), quickstart scale without pushes, 2 seeds per variant=$(pick_root ablation_paper)" \
  --bench="$(bench bench_env.md)" --bench_sharded="$(bench bench_sharded.md)" \
  --bench_eval="$(bench bench_eval.md)" --bench_train="$(bench bench_train.txt)" \
  --bench_friction="$(bench bench_friction.md)" \
  --notes=docs/results_notes.md "$@"

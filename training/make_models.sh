#!/usr/bin/env bash
# Regenerate the synthetic data, train, export and evaluate the three bundled models, then write
# the model store (manifests, object set, pipelines, model cards) and examples/.
#
#   bash training/make_models.sh            # from the repository root; resumable
#
# Two rounds, as the bundled models were made: round 1 on `train` (3000 frames, sparse clutter,
# seed 0), round 2 resumes on `train` + `train_dense` (700 frames, dense clutter with mutual
# occlusion, seed 2). Evaluation on `test` (500 frames, sparse clutter, seed 1) and `test_dense`
# (200 frames, dense clutter, seed 5).
# Training resumes from training/checkpoints/ (gitignored), so a run cut short continues where it
# stopped when started again; data generation is skipped when the split is complete.
# Round 1 runs a fixed number of epochs per model (cosine learning rate over them); round 2 runs
# for a wall-time budget, with the cosine (from lr 1e-3) spread over that time; round 3 is a
# 13-minute polish from lr 3e-4.
# Knobs (environment): TRAIN_FRAMES (3000), DENSE_FRAMES (700), TEST_FRAMES (500), R1_DET (14),
# R1_KP2D (9), R1_KP3D (8) epochs; R2_MINUTES (61) per model; PY (.venv/bin/python), WORKERS (2).
# Needs Mesa's EGL (apt packages below) for headless rendering; installs them when run as root.
# Wall time on this 2-core machine (shared with other work): ~10 min data, ~2 h training (the three
# models in parallel: round 1 ~40 min, round 2 62 min, round 3 13 min), ~5 min export + evaluation.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
DATA=${DATA:-training/data/lmo_syn}
TRAIN_FRAMES=${TRAIN_FRAMES:-3000}
DENSE_FRAMES=${DENSE_FRAMES:-700}
TEST_FRAMES=${TEST_FRAMES:-500}
DENSE_TEST_FRAMES=${DENSE_TEST_FRAMES:-200}
R1_DET=${R1_DET:-14}; R1_KP2D=${R1_KP2D:-9}; R1_KP3D=${R1_KP3D:-8}
R2_MINUTES=${R2_MINUTES:-61}
WORKERS=${WORKERS:-2}

if ! ldconfig -p | grep -q libEGL_mesa; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri
  else
    echo "need Mesa EGL: apt-get install libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri" >&2
    exit 1
  fi
fi
"$PY" -m pip install -q -e '.[train,test]'

gen() {  # split frames seed clutter
  if [ ! -f "$DATA/$1/.complete" ]; then
    rm -rf "${DATA:?}/$1"
    LP_NUM_THREADS=1 "$PY" -m training.generate --out "$DATA" --split "$1" --frames "$2" \
      --seed "$3" --clutter "$4" --workers "$WORKERS"
    touch "$DATA/$1/.complete"
  fi
}
gen train "$TRAIN_FRAMES" 0 sparse
gen train_dense "$DENSE_FRAMES" 2 dense
gen test "$TEST_FRAMES" 1 sparse
gen test_dense "$DENSE_TEST_FRAMES" 5 dense

mkdir -p training/checkpoints/logs
train_round() {  # round, then the training options, then the splits
  local r=$1 opts=$2
  shift 2
  local splits=()
  for s in "$@"; do splits+=(--split "$s"); done
  # the three trainings share the cores: one torch thread each, in parallel
  # shellcheck disable=SC2086
  {
    "$PY" -m training.train_detector --data "$DATA" "${splits[@]}" --threads 1 --resume \
      ${opts//@/$R1_DET} > "training/checkpoints/logs/r${r}_detector.log" 2>&1 &
    "$PY" -m training.train_pose --kind kp2d --data "$DATA" "${splits[@]}" --threads 1 --resume \
      ${opts//@/$R1_KP2D} > "training/checkpoints/logs/r${r}_kp2d.log" 2>&1 &
    "$PY" -m training.train_pose --kind kp3d --data "$DATA" "${splits[@]}" --threads 1 --resume \
      ${opts//@/$R1_KP3D} > "training/checkpoints/logs/r${r}_kp3d.log" 2>&1 &
    wait
  }
}
# round 1: "@" stands for each model's epoch count
train_round 1 "--epochs @" train
# round 2: epochs unbounded, stopped by the time budget
if [ ! -f training/checkpoints/round2.done ]; then
  train_round 2 "--epochs 1000 --lr 1e-3 --max-minutes $((R2_MINUTES + 1)) --anneal-minutes $R2_MINUTES" \
    train train_dense
  touch training/checkpoints/round2.done
fi
# round 3: a short low-rate polish
if [ ! -f training/checkpoints/round3.done ]; then
  train_round 3 "--epochs 1000 --lr 3e-4 --max-minutes 13 --anneal-minutes 12.5" train train_dense
  touch training/checkpoints/round3.done
fi

"$PY" -m training.export --store model_store
"$PY" -m training.build_store --store model_store
# evaluation: `sextant eval --pipeline` for lmo-rgb and lmo-rgbd (the service's pipeline and
# scoring, in process), plus the detector recall; reports under training/checkpoints/eval*/
"$PY" -m training.evaluate --data "$DATA" --split test --frames "$TEST_FRAMES" --store model_store
"$PY" -m training.evaluate --data "$DATA" --split test_dense --frames "$DENSE_TEST_FRAMES" \
  --store model_store --out training/checkpoints/eval_dense.json
"$PY" -m training.model_cards --store model_store
"$PY" -m training.make_examples --out examples --seed 3

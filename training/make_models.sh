#!/usr/bin/env bash
# Regenerate the synthetic data, train, export and evaluate the three bundled models, then write
# the model store (manifests, object set, pipelines, model cards) and examples/.
#
#   bash training/make_models.sh            # from the repository root; resumable
#
# Training resumes from training/checkpoints/ (gitignored), so a run cut short continues where it
# stopped when started again; data generation is skipped when the split already exists.
# Knobs (environment): TRAIN_FRAMES (3000), TEST_FRAMES (500), EPOCHS_DET (8), EPOCHS_KP2D (14),
# EPOCHS_KP3D (8), MAX_MINUTES (per model and run, default unlimited), PY (.venv/bin/python).
# Needs Mesa's EGL (apt packages below) for headless rendering; installs them when run as root.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
DATA=${DATA:-training/data/lmo_syn}
TRAIN_FRAMES=${TRAIN_FRAMES:-3000}
TEST_FRAMES=${TEST_FRAMES:-500}
EPOCHS_DET=${EPOCHS_DET:-8}
EPOCHS_KP2D=${EPOCHS_KP2D:-14}
EPOCHS_KP3D=${EPOCHS_KP3D:-8}
MAX_MINUTES=${MAX_MINUTES:-1000000}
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

gen() {  # split frames seed
  if [ ! -f "$DATA/$1/.complete" ]; then
    rm -rf "${DATA:?}/$1"
    LP_NUM_THREADS=1 "$PY" -m training.generate --out "$DATA" --split "$1" --frames "$2" \
      --seed "$3" --workers "$WORKERS"
    touch "$DATA/$1/.complete"
  fi
}
gen train "$TRAIN_FRAMES" 0
gen test "$TEST_FRAMES" 1

mkdir -p training/logs
# the three trainings share the cores: one torch thread each, in parallel
"$PY" -m training.train_detector --data "$DATA" --epochs "$EPOCHS_DET" --threads 1 \
  --max-minutes "$MAX_MINUTES" --resume > training/logs/detector.log 2>&1 &
"$PY" -m training.train_pose --kind kp2d --data "$DATA" --epochs "$EPOCHS_KP2D" --threads 1 \
  --max-minutes "$MAX_MINUTES" --resume > training/logs/kp2d.log 2>&1 &
"$PY" -m training.train_pose --kind kp3d --data "$DATA" --epochs "$EPOCHS_KP3D" --threads 1 \
  --max-minutes "$MAX_MINUTES" --resume > training/logs/kp3d.log 2>&1 &
wait

"$PY" -m training.export --store model_store
"$PY" -m training.build_store --store model_store
"$PY" -m training.evaluate --data "$DATA" --split test --frames "$TEST_FRAMES" --store model_store
"$PY" -m training.model_cards --store model_store
"$PY" -m training.make_examples --out examples --seed 3

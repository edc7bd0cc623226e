"""Where training keeps its generated data and checkpoints (both gitignored), and the fp16
weights of every finished stretch (committed: the next round resumes from them)."""

from pathlib import Path

TRAINING_DIR = Path(__file__).resolve().parent
CKPT_DIR = TRAINING_DIR / "checkpoints"
DATA_DIR = TRAINING_DIR / "data"
WEIGHTS_DIR = TRAINING_DIR / "weights"

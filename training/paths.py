"""Where training keeps its generated data and checkpoints (both gitignored)."""

from pathlib import Path

TRAINING_DIR = Path(__file__).resolve().parent
CKPT_DIR = TRAINING_DIR / "checkpoints"
DATA_DIR = TRAINING_DIR / "data"

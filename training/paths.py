"""Where training keeps its generated data and checkpoints (both gitignored), the fp16
weights of every finished stretch (committed: the next round resumes from them), and the
evaluation scores and export records the model cards are written from (committed, so that a new
machine can rewrite the cards without re-running every evaluation)."""

from pathlib import Path

TRAINING_DIR = Path(__file__).resolve().parent
CKPT_DIR = TRAINING_DIR / "checkpoints"
DATA_DIR = TRAINING_DIR / "data"
WEIGHTS_DIR = TRAINING_DIR / "weights"
EVALS_DIR = TRAINING_DIR / "evals"


def record_path(name: str) -> Path | None:
    """``name`` (an evaluation or export record) in EVALS_DIR (committed), else in CKPT_DIR
    (this machine's, from before records were committed); None when in neither."""
    return next((d / name for d in (EVALS_DIR, CKPT_DIR) if (d / name).exists()), None)

"""The model cards' backbone-ablation table comes from training/ablation.py's record."""

from __future__ import annotations

from training.model_cards import ablation_section


def test_ablation_table_has_a_row_per_variant_and_split() -> None:
    figs = {
        "steps": 700,
        "train_minutes": 25.0,
        "kp_error_px_median": 6.25,
        "kp_within_5px": 40.0,
        "add_s_01d": 12.5,
    }
    record = {
        "command": "python -m training.ablation score",
        "variants": {"imagenet": {"test_shift": figs}, "scratch": {"test_shift": figs}},
    }
    lines = ablation_section(record)
    rows = [line for line in lines if line.startswith("| test_shift")]
    assert rows == [
        "| test_shift | imagenet | 700 | 25 | 6.2 | 40.0% | 12.5% |",
        "| test_shift | scratch | 700 | 25 | 6.2 | 40.0% | 12.5% |",
    ]
    assert "Command: `python -m training.ablation score`." in lines

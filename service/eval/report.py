"""Writing evaluation reports: ``scores.json``, ``report.md`` and one accuracy curve PNG per object.

The markdown table has one row per object and one column per metric (percentages, as in the
papers' tables), then a mean row (the unweighted mean over objects); below it the BOP 2019
average recalls (pooled over all targets), detection precision/recall and speed. Curves plot
ADD(-S) accuracy against the threshold 0..10 cm (as DON6D's Fig. 7), drawn with OpenCV.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

__all__ = ["write_report", "markdown_table", "draw_curve", "COLUMNS"]

# (key in per_object rows, column title)
COLUMNS: tuple[tuple[str, str], ...] = (
    ("ADD(-S)_0.1d", "ADD(-S) 0.1d"),
    ("ADD(-S)_AUC", "ADD(-S) AUC"),
    ("proj_5px", "2D proj 5px"),
    ("5deg5cm", "5°5cm"),
    ("AR_MSSD", "AR_MSSD"),
    ("AR_MSPD", "AR_MSPD"),
    ("AR_VSD", "AR_VSD"),
    ("det_precision", "det P"),
    ("det_recall", "det R"),
)


def _pct(v: Any) -> str:
    return "–" if v is None else f"{100.0 * float(v):.1f}"


def markdown_table(scores: Mapping[str, Any], names: Mapping[int, str] | None = None) -> str:
    """The per-object table (objects as rows, metrics as columns, a mean row), in percent."""
    per_object = scores.get("per_object", {})
    cols = [(k, t) for k, t in COLUMNS if any(r.get(k) is not None for r in per_object.values())]
    head = "| object | targets | " + " | ".join(t for _, t in cols) + " |"
    sep = "|---|---:|" + "---:|" * len(cols)
    lines = [head, sep]
    for obj, row in per_object.items():
        name = (names or {}).get(int(obj))
        label = f"{obj} {name}" if name else str(obj)
        if row.get("symmetric"):
            label += " *"
        cells = " | ".join(_pct(row.get(k)) for k, _ in cols)
        lines.append(f"| {label} | {row['n_targets']} | {cells} |")
    mean = scores.get("mean_over_objects", {})
    total = sum(r["n_targets"] for r in per_object.values())
    lines.append(f"| **mean** | {total} | " + " | ".join(_pct(mean.get(k)) for k, _ in cols) + " |")
    return "\n".join(lines)


def _summary(scores: Mapping[str, Any]) -> list[str]:
    bop = scores.get("bop19", {})
    out = ["", "## BOP 2019 (pooled over all targets)", ""]
    ar_label = "AR" if bop.get("vsd_available") else "AR (MSSD and MSPD only: no depth images)"
    for key, label in (
        ("AR", ar_label),
        ("AR_VSD", "AR_VSD"),
        ("AR_MSSD", "AR_MSSD"),
        ("AR_MSPD", "AR_MSPD"),
    ):
        out.append(f"- {label}: {_pct(bop.get(key))}")
    det = scores.get("detection", {})
    if det:
        out += [
            "",
            "## Detection (projected model box IoU >= 0.5)",
            "",
            f"- precision: {_pct(det.get('precision'))}, recall: {_pct(det.get('recall'))} "
            f"({det.get('true_positives')} TP, {det.get('false_positives')} FP)",
        ]
    speed = scores.get("speed")
    if speed:
        out += ["", "## Speed", ""]
        if not speed.get("images_timed") and not speed.get("stage_median_ms"):
            out.append("- no timings (the results' time column is -1)")
        for k, v in speed.items():
            if isinstance(v, Mapping):
                out.append(f"- {k}: " + ", ".join(f"{s} {x:.1f}" for s, x in v.items()))
            elif v is not None:
                out.append(f"- {k}: {v:.3f}" if isinstance(v, float) else f"- {k}: {v}")
    c = scores.get("counts", {})
    out += [
        "",
        f"{c.get('images', 0)} images, {c.get('targets', 0)} targets, "
        f"{c.get('estimates', 0)} estimates scored. * = symmetric object (ADD-S).",
    ]
    return out


def draw_curve(
    thresholds_mm: Sequence[float],
    accuracy: Sequence[float],
    title: str,
    size: tuple[int, int] = (480, 360),
) -> np.ndarray:
    """An accuracy-threshold plot as a BGR uint8 image (W, H = size): x 0..10 cm, y 0..100 %."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 56, 16, 34, 44
    pw, ph = w - left - right, h - top - bottom
    grey, black, blue = (200, 200, 200), (0, 0, 0), (200, 80, 20)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for i in range(11):
        x = left + round(pw * i / 10)
        y = top + ph - round(ph * i / 10)
        cv2.line(img, (x, top), (x, top + ph), grey, 1)
        cv2.line(img, (left, y), (left + pw, y), grey, 1)
        if i % 2 == 0:
            cv2.putText(img, f"{i}", (x - 4, top + ph + 16), font, 0.4, black, 1, cv2.LINE_AA)
            cv2.putText(img, f"{10 * i}", (left - 28, y + 4), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), black, 1)
    t = np.asarray(thresholds_mm, dtype=np.float64)
    a = np.asarray(accuracy, dtype=np.float64)
    if t.size:
        xs = left + np.round(pw * np.clip(t / 100.0, 0, 1)).astype(int)
        ys = top + ph - np.round(ph * np.clip(a, 0, 1)).astype(int)
        pts = np.stack([xs, ys], axis=1).reshape(-1, 1, 2).astype(np.int32)
        cv2.polylines(img, [pts], False, blue, 2, cv2.LINE_AA)
    cv2.putText(img, title, (left, 22), font, 0.5, black, 1, cv2.LINE_AA)
    cv2.putText(
        img, "threshold (cm)", (left + pw // 2 - 50, h - 10), font, 0.45, black, 1, cv2.LINE_AA
    )
    cv2.putText(img, "%", (8, top + ph // 2), font, 0.45, black, 1, cv2.LINE_AA)
    return img


def write_report(
    out_dir: str | Path,
    scores: Mapping[str, Any],
    *,
    title: str = "Evaluation",
    names: Mapping[int, str] | None = None,
) -> dict[str, Path]:
    """Write ``scores.json``, ``report.md`` and ``curves/obj_XXXXXX.png``; returns their paths."""
    out = Path(out_dir)
    (out / "curves").mkdir(parents=True, exist_ok=True)
    paths = {"scores": out / "scores.json", "report": out / "report.md"}
    paths["scores"].write_text(json.dumps(scores, indent=2, sort_keys=False) + "\n")
    md = [f"# {title}", "", markdown_table(scores, names), *_summary(scores), ""]
    for obj, curve in scores.get("curves", {}).items():
        auc = scores["per_object"][obj].get("ADD(-S)_AUC")
        label = f"object {obj}: ADD(-S) accuracy, AUC {_pct(auc)}"
        img = draw_curve(curve["thresholds_mm"], curve["accuracy"], label)
        p = out / "curves" / f"obj_{int(obj):06d}.png"
        cv2.imwrite(str(p), img)
        paths[f"curve_{obj}"] = p
        md.append(f"![object {obj}](curves/{p.name})")
    paths["report"].write_text("\n".join(md) + "\n")
    return paths

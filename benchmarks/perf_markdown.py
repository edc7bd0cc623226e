"""The performance report's targets, its markdown page and its plots, from the results dict."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from benchmarks.bench_gpu import gpu_markdown, gpu_target
from benchmarks.perf_inprocess import STAGES as PIPELINE_STAGES
from service.bench.plot import Series, line_chart, side_by_side, write_png
from service.bench.report import format_table


def _at(steps: list[dict], c: int) -> dict | None:
    return next((s for s in steps if s["concurrency"] == c), None)


def _best_raw(raw: list[dict], role: str) -> dict | None:
    """The raw-onnxruntime row of ``role`` (detector / pose) with the most items per second."""
    rows = [x for x in raw if x["role"] == role]
    return max(rows, key=lambda x: x["items_per_s"]) if rows else None


def _raw_limit_fps(raw: list[dict], crops_per_frame: float) -> float | None:
    """Frames/s the two models alone allow: each at its best per-item cost (over the measured
    batch sizes), one detector image plus ``crops_per_frame`` pose crops a frame."""
    det, pose = _best_raw(raw, "detector"), _best_raw(raw, "pose")
    if det is None or pose is None or det["items_per_s"] <= 0 or pose["items_per_s"] <= 0:
        return None
    return 1.0 / (1.0 / det["items_per_s"] + crops_per_frame / pose["items_per_s"])


def _against_ceiling(r: dict[str, Any], needed_rps: float) -> str:
    """The throughput a target needs, beside the models' own ceiling (section 1)."""
    cap = r.get("ceiling")
    if not cap:
        return ""
    verdict = "above" if needed_rps > cap["fps"] else "within"
    return (
        f"; the target needs {needed_rps:.1f} req/s, {verdict} the models' ceiling of "
        f"{cap['fps']:.1f} frames/s on this machine"
    )


def evaluate_targets(r: dict[str, Any]) -> list[tuple[str, str, bool | None]]:
    """The performance issue's targets (ratios in one run) and the default pipeline's cost."""
    svc = r["http"].get("sextant") or []
    naive = r["http"].get("naive") or []
    lit = r["http"].get("litserve") or []
    inproc = r["inprocess"]
    out: list[tuple[str, str, bool | None]] = []
    if svc and lit and any(s["latency_ms"] for s in lit):
        peak = max((s for s in lit if s["latency_ms"]), key=lambda s: s["throughput_rps"])
        ok = [
            s
            for s in svc
            if s["latency_ms"] and s["latency_ms"]["p99"] <= peak["latency_ms"]["p99"]
        ]
        best = max(ok, key=lambda s: s["throughput_rps"], default=None)
        met = best is not None and best["throughput_rps"] >= 1.2 * peak["throughput_rps"]
        detail = (
            f"LitServe peak {peak['throughput_rps']:.1f} req/s at p99 "
            f"{peak['latency_ms']['p99']:.1f} ms (c={peak['concurrency']}); service best at "
            f"p99 <= that: "
            + (
                f"{best['throughput_rps']:.1f} req/s (c={best['concurrency']}, "
                f"{best['throughput_rps'] / peak['throughput_rps']:.2f}x)"
                if best
                else "none"
            )
        )
        detail += _against_ceiling(r, 1.2 * peak["throughput_rps"])
        out.append(("peak throughput >= 1.2x LitServe's at equal or lower p99", detail, met))
    s16, n16 = _at(svc, 16), _at(naive, 16)
    if s16 and n16 and n16["throughput_rps"] > 0:
        ratio = s16["throughput_rps"] / n16["throughput_rps"]
        out.append(
            (
                ">= 2x the naive app's throughput at concurrency 16",
                f"{s16['throughput_rps']:.1f} vs {n16['throughput_rps']:.1f} req/s ({ratio:.2f}x)"
                + _against_ceiling(r, 2.0 * n16["throughput_rps"]),
                ratio >= 2.0,
            )
        )
    s1, n1, single = _at(svc, 1), _at(naive, 1), _at(inproc, 1)
    if s1 and s1["latency_ms"] and n1 and n1["latency_ms"] and single:
        p50, naive_p50 = s1["latency_ms"]["p50"], n1["latency_ms"]["p50"]
        out.append(
            (
                "p50 at concurrency 1 <= the naive app's and <= in-process single-frame + 2 ms",
                f"{p50:.1f} vs naive {naive_p50:.1f} ms and in-process {single['p50_ms']:.1f} "
                "+ 2 ms",
                p50 <= naive_p50 and p50 <= single["p50_ms"] + 2.0,
            )
        )
    crops = [s["mean_crops"] for s in inproc if s.get("mean_crops")]
    limit = _raw_limit_fps(r.get("raw") or [], crops[0]) if crops else None
    if limit and inproc:
        best_fps = max(s["throughput_fps"] for s in inproc)
        out.append(
            (
                "in-process pipeline >= 50% of the raw-model limit",
                f"{best_fps:.1f} vs {limit:.1f} frames/s ({100 * best_fps / limit:.0f}%; "
                f"{crops[0]:.1f} crops a frame at each model's best batch size)",
                best_fps >= 0.5 * limit,
            )
        )
    if single and single.get("solve_ms_per_crop") is not None:
        per = single["solve_ms_per_crop"]
        out.append(
            (
                "each extra object <= 0.3 ms of solve on real model outputs",
                f"{per:.3f} ms per object (solve time / crops over the frames at c=1)",
                per <= 0.3,
            )
        )
    if single:
        out.append(
            (
                "the default pipeline <= 60 ms per 640x480 frame at concurrency 1 (in process)",
                f"p50 {single['p50_ms']:.1f} ms (pipeline {r.get('pipeline', '?')})",
                single["p50_ms"] <= 60.0,
            )
        )
    timed = [row for row in r.get("pipelines") or [] if row.get("p50_ms") is not None]
    if timed:
        slowest = max(timed, key=lambda row: row["p50_ms"])
        out.append(
            (
                "every pipeline <= 80 ms per frame at concurrency 1 (in process)",
                f"slowest {slowest['pipeline']} p50 {slowest['p50_ms']:.1f} ms "
                f"({len(timed)} pipelines, section 2)",
                slowest["p50_ms"] <= 80.0,
            )
        )
    out += geometry_targets(r.get("geometry"))
    if "gpu" in r:
        out.append(gpu_target(r["gpu"]))
    return out


def geometry_targets(text: str | None) -> list[tuple[str, str, bool | None]]:
    """The geometry core's targets from bench_geometry.py's output (median wall time of a
    call, the same run as the rest of the report)."""
    us: dict[str, float] = {}
    for line in (text or "").splitlines():
        parts = line.split()
        if len(parts) == 2 and not line.startswith("#"):
            try:
                us[parts[0]] = float(parts[1])
            except ValueError:
                continue
    out: list[tuple[str, str, bool | None]] = []
    if "pnp_ransac_lm_9" in us:
        v = us["pnp_ransac_lm_9"]
        out.append(("PnP-RANSAC+LM (9 points, 1 px noise) <= 60 us", f"{v:.1f} us", v <= 60.0))
    if "icp_depth_2000" in us:
        v = us["icp_depth_2000"] / 1000.0
        others = "; ".join(
            f"{label} {us[name] / 1000.0:.1f} ms"
            for name, label in (
                ("icp_2000_normals_given", "point-set ICP (KD-tree), normals given"),
                ("icp_2000", "with the normals estimated"),
            )
            if name in us
        )
        out.append(
            (
                "ICP (2,000 points, point-to-plane) <= 10 ms",
                f"{v:.1f} ms against the depth image (what the service runs)"
                + (f"; {others}" if others else ""),
                v <= 10.0,
            )
        )
    if "backproject_640x480" in us:
        v = us["backproject_640x480"] / 1000.0
        out.append(("back-projection of a full 640x480 frame <= 2 ms", f"{v:.2f} ms", v <= 2.0))
    return out


def write_markdown(r: dict[str, Any], out: Path, img_dir: Path) -> None:
    rel = os.path.relpath(img_dir, out.parent)
    L: list[str] = []
    m = r["machine"]
    profile = os.path.relpath(
        Path(__file__).resolve().parents[1] / "docs" / "performance-profile.md", out.parent
    )
    L += [
        "# Performance",
        "",
        f"Generated by `{r['command']}` on {r['date']} in {r['wall_s']:.0f} s.",
        "",
        "Where a frame's time goes (py-spy profiles at c=1 and at saturation) and the design "
        f"that removes the biggest costs: [performance-profile.md]({profile}); the settings "
        "chosen by A/B (no spinning threads, batch caps, warm-up sizes): "
        "[performance-settings.md](performance-settings.md).",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores available (1-minute load average "
        f"{m['load_avg_1m']} at the start), Python {m['python']}. Store "
        f"`{r['store']}`, pipeline `{r['pipeline']}` ({r['kind']}), inputs `{r['inputs']}` "
        f"({r['frames']} frames{', with depth' if r['with_depth'] else ''}). Load generator, "
        "servers and models share the same cores, so HTTP figures include the client's CPU.",
        "",
    ]
    if r["store_note"]:
        L += [f"> **Note.** {r['store_note']}", ""]
    if r["quick"]:
        L += [
            "> **Quick run** (`--quick`): short steps for a smoke test; do not quote these "
            "figures.",
            "",
        ]
    L += ["## Targets", "", "| target | measured | met |", "|---|---|---|"]
    for name, detail, met in r["targets"]:
        L.append(f"| {name} | {detail} | {'yes' if met else 'no' if met is not None else '–'} |")
    L += [
        "",
        "## 1. Raw onnxruntime throughput (in process, no HTTP, no decoding)",
        "",
        f"Command: `{r['command']}` (section 1): `session.run` on random inputs, "
        f"{r['settings']['intra_op_threads']} intra-op threads, median call time.",
        "",
        "| model | role | batch | ms / call | items / s |",
        "|---|---|---:|---:|---:|",
    ]
    for row in r["raw"]:
        L.append(
            f"| {row['model']} | {row['role']} | {row['batch']} | {row['ms_per_call']:.2f} | "
            f"{row['items_per_s']:.1f} |"
        )
    for role in ("detector", "pose"):
        b = _best_raw(r["raw"], role)
        if b is not None:
            L.append(
                f"\nBest batch size for the {role}: **{b['batch']}** "
                f"({b['items_per_s']:.1f} items/s)."
            )
    cap = r.get("ceiling")
    if cap:
        L.append(
            f"\nThe models' ceiling on this machine (nothing but the two models running, one "
            f"detector image and {cap['crops_per_frame']:.1f} pose crops a frame, pose calls of "
            f"{cap['pose_batch']}): one caller on all the intra-op threads "
            f"{cap['one_caller_fps']:.1f} frames/s, two callers side by side on one thread each "
            f"{cap['two_callers_fps']:.1f} frames/s. No server of these models can pass "
            f"**{cap['fps']:.1f} frames/s** here; the throughput targets are read against it."
        )
    L += [
        "",
        f"![raw onnxruntime throughput]({rel}/raw_onnxruntime.png)",
        "",
        "## 2. In-process pipeline (decode -> detect -> crop -> pose -> solve)",
        "",
        "`Runtime` + `PosePipeline.estimate` in one asyncio loop, N frames in flight, batching "
        "workers as configured by the store; no HTTP.",
        "",
        "| frames in flight | frames | frames / s | p50 ms | p99 ms | mean detector batch |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for s in r["inprocess"]:
        L.append(
            f"| {s['concurrency']} | {s['frames']} | {s['throughput_fps']:.1f} | "
            f"{s['p50_ms']:.1f} | {s['p99_ms']:.1f} | {s['mean_det_batch']:.2f} |"
        )
    if r.get("pipelines"):
        L += [
            "",
            "Every pipeline of the store, one frame at a time (its default refinement; depth "
            "where it takes depth): p50 frame time and the median of each stage's `timings_ms`.",
            "",
            "| pipeline | kind | frames | p50 ms | "
            + " | ".join(f"{k} ms" for k in PIPELINE_STAGES)
            + " |",
            "|---|---|---:|---:|" + "---:|" * len(PIPELINE_STAGES),
        ]
        for row in r["pipelines"]:
            if row.get("p50_ms") is None:
                L.append(f"| {row['pipeline']} | {row['kind']} | – | {row.get('skipped', '–')} |")
                continue
            st = row["stages_ms"]
            cells = " | ".join(
                "–" if st.get(k) is None else f"{st[k]:.1f}" for k in PIPELINE_STAGES
            )
            L.append(
                f"| {row['pipeline']} | {row['kind']} | {row['frames']} | "
                f"{row['p50_ms']:.1f} | {cells} |"
            )
    L += [
        "",
        "## 3. The service over HTTP",
        "",
        f"Server: `{r['servers']['sextant']}`. Load: `{r['bench_command']}` "
        "(closed loop, client-measured latency; server split = medians of `timings_ms`). The "
        "three servers of sections 3 and 4 run side by side and take each concurrency step in "
        "turn, so their figures at one step are minutes apart at most; while one is measured "
        "the other two are paused (SIGSTOP), as LitServe's idle workers poll.",
        "",
    ]
    L.append(format_table(r["http"].get("sextant") or []))
    L += ["## 4. Alternatives on the same models and inputs", ""]
    for name, title in (
        ("naive", "Naive FastAPI, batch 1 per request (`benchmarks/naive_app.py`)"),
        ("litserve", "LitServe with batching (`benchmarks/litserve_app.py`)"),
    ):
        L += [f"### {title}", "", f"Server: `{r['servers'].get(name, '–')}`.", ""]
        if r["http"].get(name) is None:
            L += [f"Not measured: {r['errors'].get(name, 'skipped')}", ""]
        else:
            L.append(format_table(r["http"][name]))
    L += [
        f"![throughput and p99 against concurrency]({rel}/http.png)",
        "",
        "## 5. Scaling",
        "",
        "Objects per image: the frame's best detection repeated K times (identical crops), "
        "timed per stage in process.",
        "",
        "| objects | crop ms | pose model ms (one call) | solve ms |",
        "|---:|---:|---:|---:|",
    ]
    for o in r["objects"]:
        L.append(
            f"| {o['objects']} | {o['crop_ms']:.2f} | {o['pose_ms']:.2f} | {o['solve_ms']:.3f} |"
        )
    L += [
        "",
        "Image size: the first frame resized (intrinsics scaled), one frame at a time.",
        "",
        "| size | megapixels | p50 ms |",
        "|---|---:|---:|",
    ]
    for s in r["sizes"]:
        L.append(f"| {s['width']}x{s['height']} | {s['megapixels']:.2f} | {s['p50_ms']:.1f} |")
    L += ["", f"![scaling]({rel}/scaling.png)", ""]
    if "gpu" in r:
        L += gpu_markdown(r["gpu"], r["command"])
    if r.get("geometry"):
        L += [
            "## Geometry micro-benchmarks",
            "",
            "Command: `python benchmarks/bench_geometry.py`",
            "",
            "```",
            r["geometry"].rstrip(),
            "```",
            "",
        ]
    out.write_text("\n".join(L) + "\n", encoding="utf-8")


def write_plots(r: dict[str, Any], img_dir: Path) -> None:
    img_dir.mkdir(parents=True, exist_ok=True)
    raw = [
        Series(
            name,
            [x["batch"] for x in r["raw"] if x["model"] == name],
            [x["items_per_s"] for x in r["raw"] if x["model"] == name],
        )
        for name in dict.fromkeys(x["model"] for x in r["raw"])
    ]
    write_png(
        str(img_dir / "raw_onnxruntime.png"),
        line_chart(raw, title="onnxruntime, in process", x_label="batch size", y_label="items/s"),
    )
    http = {k: v for k, v in r["http"].items() if v}
    thr = [
        Series(k, [s["concurrency"] for s in v], [s["throughput_rps"] for s in v])
        for k, v in http.items()
    ]
    p99 = [
        Series(
            k,
            [s["concurrency"] for s in v],
            [(s["latency_ms"] or {}).get("p99", float("nan")) for s in v],
        )
        for k, v in http.items()
    ]
    write_png(
        str(img_dir / "http.png"),
        side_by_side(
            line_chart(thr, title="throughput over HTTP", x_label="concurrency", y_label="req/s"),
            line_chart(p99, title="p99 latency (client)", x_label="concurrency", y_label="ms"),
        ),
    )
    objs, sizes = r["objects"], r["sizes"]
    k = [o["objects"] for o in objs]
    left = line_chart(
        [
            Series("solve", k, [o["solve_ms"] for o in objs]),
            Series("pose model", k, [o["pose_ms"] for o in objs]),
            Series("crop", k, [o["crop_ms"] for o in objs]),
        ],
        title="per stage vs objects per image",
        x_label="objects",
        y_label="ms",
        log2_x=False,
    )
    right = line_chart(
        [Series("p50", [s["megapixels"] for s in sizes], [s["p50_ms"] for s in sizes])],
        title="latency vs image size",
        x_label="megapixels",
        y_label="ms",
        log2_x=False,
    )
    write_png(str(img_dir / "scaling.png"), side_by_side(left, right))

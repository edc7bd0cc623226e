"""The markdown report of ``benchmarks/profile_frame.py``."""

from __future__ import annotations

from typing import Any

from benchmarks.profile_fold import BUCKETS, TOP_N


def _f(x: float | None, digits: int = 1) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _titles(r: dict[str, Any]) -> dict[str, str]:
    c = r["http"]["concurrency"] if r.get("http") else "?"
    return {"inprocess": "(a) c=1 in process", "http": f"(b) HTTP c={c}"}


def _situation_lines(key: str, s: dict[str, Any], title: str) -> list[str]:
    p, u = s["profiled"], s.get("unprofiled")
    cpu = s.get("process_cpu_cores", s.get("server_cpu_cores"))
    cpu_u = s.get("process_cpu_cores_unprofiled", s.get("server_cpu_cores_unprofiled"))
    unit = "frames/s" if key == "inprocess" else "req/s"
    who = f"pipeline `{s['pipeline']}`"
    if key == "inprocess":
        who += f", {s['intra_op_threads']} intra-op threads"
    else:
        b = s["batch_from_responses"]
        who += (
            f"; load generator {_f(s['loadgen_cpu_cores'], 2)} cores; mean batch detector "
            f"{_f(b['mean_detector_batch'], 2)}, pose {_f(b['mean_pose_batch'], 2)}"
        )
    out = [
        f"- **{title}** ({who}). Under py-spy: {p['ok']} ok in {p['window_s']:g} s, "
        f"**{_f(p['per_s'], 2)} {unit}**, p50 {_f(p['p50_ms'])} ms, p99 {_f(p['p99_ms'])} ms, "
        f"errors {p['errors']}; process CPU {_f(cpu, 2)} cores."
    ]
    if u:
        out.append(
            f"  Without py-spy just before: {u['ok']} ok in {u['window_s']:g} s, "
            f"{_f(u['per_s'], 2)} {unit}, p50 {_f(u['p50_ms'])} ms, p99 {_f(u['p99_ms'])} ms; "
            f"process CPU {_f(cpu_u, 2)} cores."
        )
    line = (
        f"  Samples: {s['ticks']} ticks in {_f(s['wall_s'])} s ({_f(s['ticks_per_s'])}/s"
        + (", py-spy fell behind" if s.get("py_spy_behind") else "")
        + f"); on average {s['running_threads']:g} Python threads running or ready to, "
        f"{s['idle_threads']:g} waiting"
    )
    if s.get("gil"):
        line += f"; the GIL held {s['gil']['held_pct']:g}% of the time"
    out.append(line + ".")
    return out


def markdown(r: dict[str, Any]) -> str:
    m, L = r["machine"], []
    L += [
        "# Profile of one frame",
        "",
        f"Command: `{r['command']}`",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; load average "
        f"(1, 5, 15 min) {r['load_avg_start']} at the start, {r['load_avg_end']} at the end. "
        f"py-spy {r['py_spy_version']}, --rate {r['rate']}, "
        f"{'with' if r['native'] else 'without'} native frames; {r['seconds']:g} s recorded "
        f"per situation, then {r['gil_seconds']:g} s of GIL holders only.",
        "",
    ]
    titles = _titles(r)
    sits = [(k, r[k]) for k in ("inprocess", "http") if r.get(k)]
    for key, s in sits:
        L += _situation_lines(key, s, titles[key])
    gil = all(s.get("gil") for _, s in sits)
    L += [
        "",
        "## Samples per bucket",
        "",
        "Self: % of the running threads' samples whose innermost claimed frame is the "
        "bucket's; incl: % with any frame of the bucket"
        + ("; GIL: % of the time the bucket held the GIL." if gil else "."),
        "",
        "| bucket |"
        + "".join(f" {titles[k]} self | incl |" + (" GIL |" if gil else "") for k, _ in sits),
        "|---|" + ("---:|---:|" + ("---:|" if gil else "")) * len(sits),
    ]
    tables = {k: {row["bucket"]: row for row in s["buckets"]} for k, s in sits}
    for b in BUCKETS:
        cells = ""
        for k, s in sits:
            cells += f" {_f(tables[k][b]['self_pct'])} | {_f(tables[k][b]['incl_pct'])} |"
            if gil:
                cells += f" {_f(s['gil']['by_bucket_pct'][b])} |"
        L.append(f"| {b} |{cells}")
    if gil:
        held = "".join(f" | | {_f(s['gil']['held_pct'])} |" for _, s in sits)
        L.append(f"| **all** (GIL held) |{held}")
    L += [
        "",
        "## Stages (ms, the service's own timings)",
        "",
        "Median and mean under py-spy; in brackets the median of the window just before, "
        "without it. The samples weigh a stage by its mean.",
        "",
        "| stage |" + "".join(f" {titles[k]} median | mean |" for k, _ in sits),
        "|---|" + "---:|---:|" * len(sits),
    ]
    stages: list[str] = []
    for _, s in sits:
        stages += [k for k in s["profiled"]["stage_medians_ms"] if k not in stages]
    for st in stages:
        cells = ""
        for _, s in sits:
            prof = s["profiled"]["stage_medians_ms"].get(st)
            mean = s["profiled"].get("stage_means_ms", {}).get(st)
            unprof = (s.get("unprofiled") or {}).get("stage_medians_ms", {}).get(st)
            cells += f" {_f(prof, 2)}" + (f" ({_f(unprof, 2)})" if unprof is not None else "")
            cells += f" | {_f(mean, 2)} |"
        L.append(f"| {st} |{cells}")
    for key, s in sits:
        L += [
            "",
            f"## Top {TOP_N} functions by self time, {titles[key]}",
            "",
            "| function | self % | incl % | bucket |",
            "|---|---:|---:|---|",
        ]
        for row in s["top"]:
            fn = row["function"].replace("|", "\\|")
            L.append(
                f"| `{fn}` | {_f(row['self_pct'])} | {_f(row['incl_pct'])} | {row['bucket']} |"
            )
        if s.get("gil"):
            top = ", ".join(f"`{g['function']}` {_f(g['held_pct'])}%" for g in s["gil"]["top"])
            L += ["", f"GIL held, innermost frames (% of the time): {top}."]
    return "\n".join(L) + "\n"

"""Markdown tables and reports from ``evaluation.summarize`` output."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from experiments.evaluation import LOST_THRESHOLD_M


def _ci(d: Mapping[str, float] | None, fmt: str = "{:.2f}", scale: float = 1.0, signed: bool = False) -> str:
    if not d:
        return "-"
    f = (lambda v: ("+" if v >= 0 else "") + fmt.format(v)) if signed else fmt.format
    return f"{f(d['value'] * scale)} [{f(d['low'] * scale)}, {f(d['high'] * scale)}]"


def summary_tables(summary: Mapping[str, Any]) -> str:
    """One table per window: IQM (m), change vs the reference (%), P(better than the reference)."""
    ref = summary.get("reference")
    conf = int(round(100 * summary["bootstrap"]["confidence"]))
    lines = [
        f"{summary['episodes']} episodes x {summary['steps']} steps, evaluation seeds "
        f"{summary['seed']}..{summary['seed'] + summary['episodes'] - 1} (identical initial states for every policy). "
        f"Step t is the state after the t-th action. Brackets: {conf}% stratified bootstrap CI "
        f"({summary['bootstrap']['reps']} replicates; relative change {summary['bootstrap']['relative_change']}, "
        f"probability of improvement {summary['bootstrap']['probability_of_improvement']}).",
        "",
    ]
    for label in summary["windows"]:
        lines.append(f"**{label}**")
        lines.append("")
        head = f"| policy | IQM error (m) | mean of per-step IQM (m) | mean per-step SD (m) |"
        sep = "|---|---:|---:|---:|"
        if ref:
            head += f" change vs {ref} | P(lower error than {ref}) |"
            sep += "---:|---:|"
        lines += [head, sep]
        for name, entry in summary["policies"].items():
            win = entry["windows"][label]
            row = f"| {name} | {_ci(win['iqm_m'])} | {win['mean_of_step_iqm_m']:.2f} | {win['sd_m']:.2f} |"
            if ref:
                if name == ref:
                    row += " (reference) | (reference) |"
                else:
                    row += f" {_ci(win.get('relative_change'), '{:.1f}%', 100.0, signed=True)} | {_ci(win.get('probability_of_improvement'))} |"
            lines.append(row)
        lines.append("")
    lines.append("**Episodes**")
    lines.append("")
    lines.append(
        "| policy | IQM error after reset (m) | IQM error at the last step (m) | terminated episodes | "
        "terminated by far / near / collision | "
        f"targets lost (> {LOST_THRESHOLD_M:g} m at the last step) | episodes with a tracker collision | mean return |"
        + (f" return - {ref}, paired |" if ref else "")
    )
    lines.append("|---|---:|---:|---:|---:|---:|---:|---:|" + ("---:|" if ref else ""))
    for name, entry in summary["policies"].items():
        causes = entry.get("terminated_by")
        row = (
            f"| {name} | {entry['initial_error_iqm_m']:.1f} | {entry['final_error_iqm_m']:.3f} | "
            f"{entry['terminated_episodes']} / {summary['episodes']} | "
            f"{' / '.join(str(v) for v in causes.values()) if causes else '-'} | {100 * entry['lost_target_fraction']:.1f}% | "
            f"{entry['collision_episodes']} | {entry['mean_return']:.1f} |"
        )
        if ref:
            row += " (reference) |" if name == ref else f" {_ci(entry.get('return_vs_reference'), '{:.1f}', signed=True)} |"
        lines.append(row)
    lines.append("")
    return "\n".join(lines)


def per_step_table(errors: Mapping[str, np.ndarray], steps: Sequence[int] = (1, 2, 3, 5, 10, 25, 50, 75, 100, 150, 200)) -> str:
    from experiments import metrics

    names = list(errors)
    lines = ["| step | " + " | ".join(f"{n}: IQM +- SD (m)" for n in names) + " |", "|---:|" + "---:|" * len(names)]
    stats = {n: metrics.per_step_stats(e) for n, e in errors.items()}
    horizon = min(e.shape[1] for e in errors.values())
    for t in steps:
        if t > horizon:
            continue
        cells = [f"{stats[n]['iqm'][t - 1]:.2f} +- {stats[n]['sd'][t - 1]:.2f}" for n in names]
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure_links(files: Sequence[str], relative_to: Path, caption: str) -> str:
    png = [f for f in files if f.endswith(".png")]
    if not png:
        return ""
    rel = Path(png[0]).resolve().relative_to(relative_to.resolve()) if Path(png[0]).resolve().is_relative_to(relative_to.resolve()) else Path(png[0])
    svg = Path(rel).with_suffix(".svg")
    return f"![{caption}]({rel})\n\n*{caption}* ([SVG]({svg}))\n"


def to_jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: Path, data: Any) -> None:
    """``data`` as JSON in ``path``, atomically: a temporary file in the same folder, then
    ``os.replace``, so a reader or a kill sees the old file or the new one, never a torn one."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(to_jsonable(data), indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)

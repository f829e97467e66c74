"""``rostrack evaluate`` and ``rostrack compare``: the protocol on policies and baselines, side by side.

Which env config a comparison runs on: ``--config`` if given; else the training env of the first
learned policy in the list; else ``TrackingConfig.preset("test2b")`` (the paper's comparison,
section V-D: Test 2b reward, 15 m depth, Gaussian range noise sigma 1 m with +1% bias). ``--set``
overrides apply on top (``--set env.depth_m=200``). Every policy runs on that same config and the
same episode seeds; a learned policy whose training env differs is listed in the report.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

from experiments import plots, reporting
from experiments.errors import UserError
from experiments.evaluation import EvaluationResult, evaluate_policy, save_result, summarize
from experiments.policies import PolicySpec, resolve_policy

# Fields that change what the policy faces (not just the reward); a difference is reported.
PHYSICS_FIELDS = (
    "num_trackers", "num_targets", "dt_s", "speed_mps", "max_yaw_step_rad", "yaw_noise_std_rad",
    "max_current_mps", "depth_m", "max_depth_m", "target_motion", "max_target_speed_mps",
    "range_noise", "range_noise_m", "range_bias", "max_range_km", "range_dropout", "ls_window",
    "observation_layout",
)


def eval_run_config(specs: Sequence[PolicySpec], config_path: str | None, overrides: Sequence[str]) -> Any:
    from experiments.config import default_config, load_config

    if config_path:
        return load_config(config_path, overrides)
    learned = [s for s in specs if s.train_config is not None]
    if learned:
        return learned[0].train_config.with_overrides(overrides)
    return default_config(env={"preset": "test2b"}).with_overrides(overrides)


def env_differences(spec: PolicySpec, env: Any) -> list[str]:
    if spec.env_config is None:
        return []
    trained = spec.env_config
    return [
        f"{f}: trained {getattr(trained, f)!r}, evaluated {getattr(env, f)!r}"
        for f in PHYSICS_FIELDS
        if getattr(trained, f) != getattr(env, f)
    ]


def run_protocol(
    specs: Sequence[PolicySpec],
    env: Any,
    episodes: int,
    steps: int,
    seed: int,
    batch_size: int = 1024,
    record: int = 1,
    progress: Any = None,
) -> list[EvaluationResult]:
    names = [s.name for s in specs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise UserError(f"policy names must be unique in one comparison; repeated: {', '.join(duplicates)}")
    results = []
    for spec in specs:
        start = time.perf_counter()
        policy = spec.make(env)
        result = evaluate_policy(policy, env, episodes=episodes, steps=steps, seed=seed, batch_size=batch_size, record=record, name=spec.name)
        results.append(result)
        if progress:
            progress(f"evaluated {spec.name}: {episodes} episodes x {steps} steps in {time.perf_counter() - start:.1f} s")
    return results


def compare(
    policy_specs: Sequence[str],
    out_dir: Path | None,
    config_path: str | None = None,
    overrides: Sequence[str] = (),
    episodes: int | None = None,
    steps: int | None = None,
    seed: int | None = None,
    reference: str | bool | None = None,
    reps: int | None = None,
    record: int = 1,
    title: str = "Comparison",
    progress: Any = print,
    figures: bool = True,
) -> dict[str, Any]:
    """Evaluate every policy on the same seeds; write report.md, summary.json, errors and figures."""
    specs = [resolve_policy(s) for s in policy_specs]
    run_cfg = eval_run_config(specs, config_path, overrides)
    ev = run_cfg.eval
    episodes = episodes or ev.episodes
    steps = steps or ev.steps
    seed = ev.seed if seed is None else seed
    reps = reps or ev.bootstrap_reps
    if reference is None:
        reference = ev.baseline
    reference = reference or None  # False or "": no reference
    if reference:
        # A run folder or checkpoint is named by its run name once resolved.
        reference_spec = resolve_policy(reference)
        reference = reference_spec.name
        if reference not in [s.name for s in specs]:
            specs.append(reference_spec)
    results = run_protocol(specs, run_cfg.env, episodes, steps, seed, ev.batch_size, record, progress)
    summary = summarize(results, reference=reference, reps=reps, confidence=ev.confidence)
    summary["env"] = run_cfg.env.to_dict()
    summary["env_source"] = run_cfg.source
    summary["policy_sources"] = {s.name: s.source or "baseline" for s in specs}
    notes = {s.name: env_differences(s, run_cfg.env) for s in specs}
    summary["env_differences"] = {k: v for k, v in notes.items() if v}
    files: dict[str, Any] = {"errors": {}}
    if out_dir is not None:
        for res in results:
            files["errors"][res.name] = save_result(res, out_dir)["errors"]
        if figures:
            files["error_per_step"] = plots.error_per_step(
                {r.name: r.errors for r in results}, out_dir / "error_per_step",
                title=f"{episodes} paired episodes, depth {run_cfg.env.depth_m:g} m, LS window {run_cfg.env.ls_window}",
            )
            if record:
                files["trajectories"] = plots.trajectories(
                    {r.name: r.trajectories for r in results if r.trajectories is not None},
                    out_dir / "trajectories",
                )
        summary["files"] = files
        reporting.write_json(out_dir / "summary.json", summary)
        (out_dir / "report.md").write_text(compare_report(summary, results, out_dir, title), encoding="utf-8")
    summary["_results"] = results
    return summary


def compare_report(summary: dict[str, Any], results: Sequence[EvaluationResult], out_dir: Path, title: str) -> str:
    lines = [f"# {title}", ""]
    env = summary["env"]
    lines.append(
        f"Env: depth {env['depth_m']:g} m, LS window {env['ls_window']}, range noise {env['range_noise']} "
        f"{env['range_noise_m']:g} m with bias {env['range_bias']:g}, e_th {env['error_threshold_m']:g} m "
        f"(config: `{summary['env_source']}`)."
    )
    lines.append("")
    lines.append("Policies: " + ", ".join(f"`{k}` ({v})" for k, v in summary["policy_sources"].items()) + ".")
    lines.append("")
    if summary.get("env_differences"):
        lines.append("Trained on a different env than evaluated here:")
        for name, diffs in summary["env_differences"].items():
            lines.append(f"- `{name}`: " + "; ".join(diffs))
        lines.append("")
    lines.append(reporting.summary_tables(summary))
    lines.append("**Per step** (IQM over episodes +- SD)")
    lines.append("")
    lines.append(reporting.per_step_table({r.name: r.errors for r in results}))
    files = summary.get("files", {})
    if "error_per_step" in files:
        lines.append(reporting.figure_links(files["error_per_step"], out_dir, "Estimate error per step: IQM over episodes, band +- SD (paper Fig. 7)"))
    if "trajectories" in files:
        lines.append(reporting.figure_links(files["trajectories"], out_dir, "Episode 0 of every policy: tracker (blue), estimates (red), target (black star) (paper Fig. 4)"))
    lines.append("Per-episode, per-step errors in metres: " + ", ".join(f"`{Path(p).name}`" for p in files.get("errors", {}).values()) + " (`[episodes, steps]`, column t-1 = step t).")
    lines.append("")
    return "\n".join(lines)

"""``rostrack evaluate`` and ``rostrack compare``: the protocol on policies and baselines, side by side.

Which config decides the protocol (the env, and the ``[eval]`` episodes, steps and seed): ``--config``
if given; else the training config of the first learned policy in the list; else the defaults with
``TrackingConfig.preset("test2b")`` (the paper's comparison, section V-D: Test 2b reward, 15 m
depth, Gaussian range noise sigma 1 m with +1% bias). ``--episodes``, ``--steps``, ``--seed`` and
``--set`` overrides apply on top (``--set env.depth_m=200``). Where each part came from is printed
and written into the report (``protocol_origin``), and a learned policy whose own config would have
chosen another protocol is named, so the order of the arguments never decides silently. Every
policy runs on that same config and the same episode seeds; a learned policy whose training env
differs is listed in the report.

Policy names (the report's rows and the ``errors_<name>.npy`` files) must be unique: a policy is
named ``NAME=PATH`` on the command line, or gets its default name (the baseline, the run's name);
two unnamed checkpoints of one run (or two ``bench learn`` snapshots beside one ``config.toml``)
get the run's name and the checkpoint file's stem (``quick-final``, ``quick-checkpoint_000020``).

``staged_output_dir``: the report is written into a hidden sibling folder and renamed into place
at the end, so a failed comparison leaves nothing that blocks the retry (and a failed
``--overwrite`` keeps the previous report).
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Sequence

from experiments import plots, reporting
from experiments.config import BASELINES
from experiments.errors import UserError
from experiments.evaluation import EvaluationResult, evaluate_policy, save_result, summarize
from experiments.policies import PolicySpec, resolve_policy

POLICY_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.@+-]*")

# Fields that change what the policy faces (not just the reward); a difference is reported.
PHYSICS_FIELDS = (
    "num_trackers", "num_targets", "dt_s", "speed_mps", "max_yaw_step_rad", "clip_actions", "yaw_noise_std_rad",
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


def protocol_origin(specs: Sequence[PolicySpec], config_path: str | None) -> str:
    """Which config ``eval_run_config`` takes the env and the ``[eval]`` protocol from, in words."""
    if config_path:
        return f"--config {config_path}"
    learned = [s for s in specs if s.train_config is not None]
    if learned:
        first = learned[0]
        return f"the training config of the first learned policy `{first.name}` ({first.train_config.source})"
    return "the defaults with env preset test2b (no --config, no learned policy)"


def parse_policy_arg(text: str) -> tuple[str | None, str]:
    """``NAME=PATH`` -> (NAME, PATH); anything else (a baseline, an existing path) -> (None, text)."""
    if text in BASELINES or "=" not in text or Path(text).exists():
        return None, text
    name, path = text.split("=", 1)
    if not POLICY_NAME.fullmatch(name) or not path:
        raise UserError(
            f"policy {text!r}: expected NAME=PATH with a NAME of letters, digits, '_', '-', '.', '@', '+' "
            "(not leading '.', '-', '@', '+') and a policy after the '='"
        )
    return name, path


def resolve_policies(texts: Sequence[str]) -> list[PolicySpec]:
    """Resolve the command line's policies (``NAME=PATH`` or plain) to specs with unique names."""
    parsed = [parse_policy_arg(t) for t in texts]
    specs = []
    for name, path in parsed:
        spec = resolve_policy(path)
        if name is not None:
            spec.name = name
        specs.append(spec)
    explicit = [name is not None for name, _ in parsed]
    counts = Counter(s.name for s in specs)
    for spec, named in zip(specs, explicit):
        if not named and counts[spec.name] > 1 and spec.kind == "learned" and spec.source:
            spec.name = f"{spec.name}-{Path(spec.source).stem}"
    _check_unique(specs, [path for _, path in parsed])
    return specs


def _check_unique(specs: Sequence[PolicySpec], texts: Sequence[str] | None = None) -> None:
    names = [s.name for s in specs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        example = ""
        if texts:
            first = next(t for s, t in zip(specs, texts) if s.name == duplicates[0])
            example = f", e.g. a={first}"
        raise UserError(
            f"policy names must be unique in one comparison; repeated: {', '.join(duplicates)}; "
            f"name each policy NAME=PATH{example}"
        )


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
    _check_unique(specs)
    results = []
    for spec in specs:
        start = time.perf_counter()
        policy = spec.make(env)
        result = evaluate_policy(policy, env, episodes=episodes, steps=steps, seed=seed, batch_size=batch_size, record=record, name=spec.name)
        results.append(result)
        if progress:
            progress(f"evaluated {spec.name}: {episodes} episodes x {steps} steps in {time.perf_counter() - start:.1f} s")
    return results


def _reference_spec(reference: str, specs: list[PolicySpec], texts: Sequence[str]) -> str:
    """The name of the reference policy: one of ``specs`` (by its name, by the path typed for it or
    by its checkpoint), else a new spec appended to ``specs``."""
    names = [s.name for s in specs]
    if reference in names:
        return reference
    for spec, text in zip(specs, texts):
        if reference == text:
            return spec.name
    name, path = parse_policy_arg(reference)
    spec = resolve_policy(path)
    if name is not None:
        spec.name = name
    else:
        for other in specs:
            if spec.source and other.source and Path(other.source).resolve() == Path(spec.source).resolve():
                return other.name  # the same checkpoint, given another way (e.g. its run folder)
        if spec.name in names and spec.kind == "learned" and spec.source:
            spec.name = f"{spec.name}-{Path(spec.source).stem}"
    specs.append(spec)
    _check_unique(specs)
    return spec.name


@contextmanager
def staged_output_dir(path: str | Path, overwrite: bool = False, what: str = "report folder") -> Iterator[Path]:
    """Yield a fresh hidden folder beside ``path``; when the block ends without an exception it
    replaces ``path`` (an existing ``path`` is refused up front unless ``overwrite``, exactly as
    ``paths.prepare_output_dir`` refuses it); when it fails (Ctrl-C included) it is removed and an
    existing ``path`` is left as it was."""
    from experiments import paths

    path = Path(path)
    paths._check_output_dir(path, overwrite, False, what, False)  # the refusals, before any work
    paths.make_dir(path.parent if str(path.parent) else Path("."), what=f"folder of the {what}")
    staging = path.parent / f".{path.name}.partial-{os.getpid()}"
    paths.prepare_output_dir(staging, overwrite=True, what=what)
    try:
        yield staging
        if path.exists():
            paths._check_output_dir(path, overwrite, False, what, False)  # it may have appeared meanwhile
            old = path.parent / f".{path.name}.old-{os.getpid()}"
            try:
                os.replace(path, old)
            except OSError as exc:
                raise UserError(f"cannot replace {what} {path}: {exc.strerror or exc}") from None
            try:
                os.replace(staging, path)
            except OSError as exc:
                os.replace(old, path)
                raise UserError(f"cannot move the new {what} into {path}: {exc.strerror or exc}") from None
            shutil.rmtree(old, ignore_errors=True)
        else:
            try:
                os.replace(staging, path)
            except OSError as exc:
                raise UserError(f"cannot move the new {what} into {path}: {exc.strerror or exc}") from None
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def _relocate(obj: Any, old: Path, new: Path) -> Any:
    """File paths recorded under ``old`` (the staging folder) as they will be under ``new``."""
    if isinstance(obj, dict):
        return {k: _relocate(v, old, new) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_relocate(v, old, new) for v in obj]
    if isinstance(obj, str):
        p = Path(obj)
        if p.is_relative_to(old):
            return str(new / p.relative_to(old))
    return obj


def compare(
    policy_specs: Sequence[str | PolicySpec],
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
    final_dir: Path | None = None,
    announce_protocol: bool = False,
) -> dict[str, Any]:
    """Evaluate every policy on the same seeds; write report.md, summary.json, errors and figures.

    ``policy_specs``: what the command line took (``NAME=PATH`` or plain, see ``resolve_policies``)
    or resolved specs. ``final_dir``: where ``out_dir`` (a staging folder) will be renamed to; the
    paths written into summary.json are those. ``announce_protocol``: say through ``progress``,
    before evaluating, where the protocol came from (the summary and the report always say it)."""
    texts = [parse_policy_arg(s)[1] if isinstance(s, str) else s.source or s.name for s in policy_specs]
    if all(isinstance(s, str) for s in policy_specs):
        specs = resolve_policies(policy_specs)
    else:
        specs = [s if isinstance(s, PolicySpec) else resolve_policies([s])[0] for s in policy_specs]
        _check_unique(specs)
    origin = protocol_origin(specs, config_path)
    run_cfg = eval_run_config(specs, config_path, overrides)
    ev = run_cfg.eval
    protocol = {
        "from": origin,
        "overrides": list(overrides),
        "episodes": {"value": episodes or ev.episodes, "from": "--episodes" if episodes else "[eval] episodes"},
        "steps": {"value": steps or ev.steps, "from": "--steps" if steps else "[eval] steps"},
        "seed": {"value": ev.seed if seed is None else seed, "from": "--seed" if seed is not None else "[eval] seed"},
    }
    episodes, steps, seed = protocol["episodes"]["value"], protocol["steps"]["value"], protocol["seed"]["value"]
    protocol["others"] = _other_protocols(specs, config_path, run_cfg, episodes, steps, seed)
    if progress and announce_protocol:
        progress(f"protocol: {episodes} episodes x {steps} steps, seeds {seed}.., [env] and [eval] from {origin}")
        for note in protocol["others"]:
            progress(f"note: {note}; pass --config, --episodes or --steps to choose")
    reps = reps or ev.bootstrap_reps
    if reference is None:
        reference = ev.baseline
    reference = reference or None  # False or "": no reference
    if reference:
        reference = _reference_spec(reference, specs, texts)
    results = run_protocol(specs, run_cfg.env, episodes, steps, seed, ev.batch_size, record, progress)
    summary = summarize(results, reference=reference, reps=reps, confidence=ev.confidence)
    summary["env"] = run_cfg.env.to_dict()
    summary["env_source"] = run_cfg.source
    summary["protocol"] = protocol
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
        summary["files"] = _relocate(files, Path(out_dir), Path(final_dir)) if final_dir is not None else files
        reporting.write_json(out_dir / "summary.json", summary)
        (out_dir / "report.md").write_text(compare_report(summary, results, out_dir, title), encoding="utf-8")
    summary["_results"] = results
    return summary


def _other_protocols(specs: Sequence[PolicySpec], config_path: str | None, run_cfg: Any, episodes: int, steps: int, seed: int) -> list[str]:
    """The learned policies (after the one that decided) whose own config would have chosen another
    protocol or env: one sentence each."""
    notes = []
    learned = [s for s in specs if s.train_config is not None]
    for spec in learned[0 if config_path else 1 :]:
        ev = spec.train_config.eval
        parts = []
        if (ev.episodes, ev.steps, ev.seed) != (run_cfg.eval.episodes, run_cfg.eval.steps, run_cfg.eval.seed):
            parts.append(f"{ev.episodes} episodes x {ev.steps} steps from seed {ev.seed}")
        if spec.train_config.env != run_cfg.env and env_differences(spec, run_cfg.env):
            parts.append("its training env")
        if parts:
            notes.append(f"`{spec.name}`'s own config ({spec.train_config.source}) would have chosen " + " and ".join(parts))
    return notes


def compare_report(summary: dict[str, Any], results: Sequence[EvaluationResult], out_dir: Path, title: str) -> str:
    lines = [f"# {title}", ""]
    env = summary["env"]
    lines.append(
        f"Env: depth {env['depth_m']:g} m, LS window {env['ls_window']}, range noise {env['range_noise']} "
        f"{env['range_noise_m']:g} m with bias {env['range_bias']:g}, e_th {env['error_threshold_m']:g} m "
        f"(config: `{summary['env_source']}`)."
    )
    lines.append("")
    protocol = summary.get("protocol")
    if protocol:
        lines.append(
            f"Protocol: {protocol['episodes']['value']} episodes ({protocol['episodes']['from']}) x "
            f"{protocol['steps']['value']} steps ({protocol['steps']['from']}), seeds from {protocol['seed']['value']} "
            f"({protocol['seed']['from']}); `[env]` and `[eval]` from {protocol['from']}"
            + (f", with `--set {' '.join(protocol['overrides'])}`" if protocol["overrides"] else "") + "."
        )
        for note in protocol.get("others", []):
            lines.append(f"- {note}.")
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
        lines.append(reporting.figure_links(files["error_per_step"], out_dir, "Estimate error per step: IQM over episodes, band 25-75% of episodes (paper Fig. 7)"))
    if "trajectories" in files:
        lines.append(reporting.figure_links(files["trajectories"], out_dir, "Episode 0 of every policy: tracker (blue dots, ring at the start), estimates (red squares), target (black star) (paper Fig. 4)"))
    lines.append("Per-episode, per-step errors in metres: " + ", ".join(f"`{Path(p).name}`" for p in files.get("errors", {}).values()) + " (`[episodes, steps]`, column t-1 = step t).")
    lines.append("")
    return "\n".join(lines)

"""``rostrack``: train, evaluate, compare, render, sweep, bench, plot and reproduce.

Every subcommand has ``--help``. Heavy modules (torch, the env, matplotlib) are imported inside
the subcommand functions, so ``rostrack --help`` is fast. A user mistake (a missing file, a bad
config key, an existing run folder...) prints one line ``rostrack: error: ...`` on stderr and
exits with status 2; set ``ROSTRACK_DEBUG=1`` to get the traceback instead.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

from experiments.config import BASELINES, EVAL_SEED
from experiments.errors import UserError

PROG = "rostrack"
BASELINE_HELP = ", ".join(BASELINES)
POLICY_HELP = (
    "a run folder (runs/<name>), a checkpoint file inside one, a shipped policy name "
    f"(experiments/checkpoints/<name>), or a baseline ({BASELINE_HELP})"
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``rostrack train: error: ... (see --help)``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _info(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- parsing helpers
def seed_arg(text: str) -> int:
    """argparse type of a --seed: an integer in [0, 2**32 - 1] (what numpy's seeding takes)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer in [0, 2**32 - 1]") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer in [0, 2**32 - 1]")
    return value


def parse_seeds(text: str) -> list[int]:
    """``"1..5"`` -> [1, 2, 3, 4, 5]; ``"1,3,7"``; ``"4"``; mixes like ``"1..3,10"``."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if ".." in part:
                lo, hi = (int(x) for x in part.split("..", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            elif part:
                seeds.append(int(part))
    except ValueError:
        raise UserError(f"--seeds {text!r}: expected a range like 1..5, a list like 1,3,7, or one integer") from None
    if not seeds or any(s < 0 for s in seeds):
        raise UserError(f"--seeds {text!r}: expected at least one seed >= 0")
    return seeds


def _eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes (default: [eval] episodes, 100)")
    p.add_argument("--steps", type=int, default=None, help="steps per episode (default: [eval] steps, 200)")
    p.add_argument("--seed", type=seed_arg, default=None, help="first evaluation seed; episode i uses seed + i (default: [eval] seed)")
    p.add_argument("--config", default=None, help="run config whose [env]/[eval] to evaluate on (default: the policy's training config, else test2b)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value (TOML syntax), repeatable")
    p.add_argument("--bootstrap-reps", type=int, default=None, help="bootstrap replicates for the CIs (default: [eval] bootstrap_reps)")


def _positive(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise UserError(f"{name} must be >= 1, got {value}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Range-only underwater target tracking: train, evaluate and compare path planners (Masmitja et al.).")
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("train", help="train one run; writes runs/<name>/", description="Train one run from a TOML config. Writes runs/<name>/: config.toml (resolved), metrics.jsonl, TensorBoard events, checkpoints/, eval/ (final evaluation), provenance.json. Ctrl-C or SIGTERM saves a checkpoint and prints the command that resumes; a run folder another process trains in is refused.")
    p.add_argument("config", help="a TOML file, or a shipped config name (see `rostrack configs`)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value (TOML syntax), e.g. run.episodes=50; repeatable")
    p.add_argument("--out-dir", default=None, help="parent folder of the run folder (default: [run] out_dir, 'runs')")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue the run in an existing run folder from its last checkpoint")
    g.add_argument("--overwrite", action="store_true", help="delete an existing run folder first")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="the paper's protocol on one policy (100 episodes x 200 steps)", description="Evaluate a policy with the paper's protocol (section V-D): per-step errors on paired episodes, IQM over steps 1-75, 3-75, 126-200, change and probability of improvement against the predefined path.")
    p.add_argument("policy", help=POLICY_HELP)
    _eval_args(p)
    p.add_argument("--save-errors", default=None, metavar="PATH.npy", help="write the [episodes, steps] errors in metres (column t-1 = step t)")
    p.add_argument("--reference", default=None, help="reference policy for the relative change and PoI (default: [eval] baseline, predefined); 'none' for no reference")
    p.add_argument("--out", default=None, help="also write summary.json, report.md and figures into this folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of tables")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("compare", help="policies and baselines side by side on the same seeds; writes a markdown report", description="Evaluate several policies on identical episodes and write report.md (tables and figures), summary.json and errors_<name>.npy.")
    p.add_argument("policies", nargs="+", help=POLICY_HELP + "; NAME=POLICY names it in the report (two checkpoints of one run default to RUN-STEM, e.g. quick-final)")
    _eval_args(p)
    p.add_argument("--reference", default=None, help="reference policy (default: predefined, added if missing); 'none' for none")
    p.add_argument("--out", default=None, help="report folder (default: runs/compare/<names>)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report folder")
    p.add_argument("--title", default="Comparison", help="report title")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("compare-learners", help="the paper's algorithm comparison over a sweep's runs: IQMs over seeds, probabilities of improvement, performance profiles, verdicts", description="Group run folders by learner ([algo] preset) and reward test, evaluate each final policy on --episodes paired episodes, aggregate over seeds (IQM and 95%% stratified-bootstrap CIs, probability of improvement, performance profiles) and write report.md with a verdict per claim of section V-B, summary.json, scores.csv and figures/ (learning curves against episodes and wall time). Example: rostrack compare-learners runs/algocmp")
    p.add_argument("runs", nargs="+", help="run folders, or folders of run folders (a sweep's --out-dir)")
    p.add_argument("--episodes", type=int, default=1000, help="evaluation episodes per run (default 1000)")
    p.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap replicates (default 2000)")
    p.add_argument("--out", default=None, help="report folder (default runs/compare-learners)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report folder")
    p.set_defaults(func=cmd_compare_learners)

    p = sub.add_parser("render", help="write an episode as GIF/MP4 (headless)", description="Render one episode of a policy from the env's rgb_array frames.")
    p.add_argument("policy", help=POLICY_HELP)
    p.add_argument("--out", required=True, help="output file, .gif (or .mp4 with imageio-ffmpeg)")
    p.add_argument("--seed", type=seed_arg, default=0, help="env seed of the episode")
    p.add_argument("--steps", type=int, default=200, help="steps (the video stops earlier at a termination)")
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--size", type=int, default=None, help="frame size in pixels (env render_size_px)")
    p.add_argument("--view", choices=("follow", "fixed"), default="follow", help="camera: 'follow' fits each frame to the trackers' recent path and the targets (default); 'fixed' is the env's 4 km square")
    p.add_argument("--zoom", type=float, default=None, metavar="Z", help="a fixed camera Z times closer than the env's 4 km square, centred on the targets (overrides --view)")
    p.add_argument("--config", default=None, help="env config (default: the policy's training config, else test2b)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("sweep", help="many training runs: seeds x grid; the seeds of a grid point as seed ensembles, one batched update each (or a process pool, or Ray)", description="Train one run per (seed, grid point); each run is `rostrack train` with --set overrides, in its own run folder. By default the seeds of each grid point train as one seed ensemble (one process, one batched update for all its seeds), the ensembles in parallel worker processes (a grid point's seeds are dealt out over the workers when there are fewer points than workers). Writes <out-dir>/<name>-sweep/sweep.md with the final evaluations.")
    p.add_argument("config")
    p.add_argument("--seeds", default="1", help="seeds: 1..5, 1,3,7 or 4 (default 1)")
    p.add_argument("--grid", action="append", default=[], metavar="SECTION.KEY=V1,V2", help="a grid axis, repeatable (the grid is their product)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--workers", type=int, default=None, help="parallel processes (default: CPU count)")
    p.add_argument("--backend", choices=("ensemble", "process", "ray"), default="ensemble", help="ensemble (default): a grid point's seeds as seed ensembles, one process and one batched update each; process: one run per process; ray: one run per Ray task, for many machines (optional extra: pip install 'rostrack[ray]')")
    p.add_argument("--resume", action="store_true", help="continue every run of the sweep from its newest checkpoint (after a kill)")
    p.add_argument("--out-dir", default=None, help="parent folder of the run folders (default: [run] out_dir)")
    p.add_argument("--overwrite", action="store_true", help="replace existing run folders")
    p.add_argument("--dry-run", action="store_true", help="print the runs and exit")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("bench", help="environment and learner throughput tables; `bench learn`: wall time to a good policy", description="`rostrack bench`: env-steps/s of the PettingZoo and vector envs and learner updates/s. `rostrack bench learn`: train a config (default: fast) and evaluate it every few minutes of training wall time against the predefined path on paired states.")
    p.add_argument("what", nargs="?", choices=("throughput", "learn", "estimators", "tracking", "seeds"), default="throughput", help="throughput tables (default), the learning-speed table, estimator speed (`estimators`: env-steps/s per estimator and particle count, the particles-vs-error curve, and processes side by side with and without the sweep's share of the cores), moving-target accuracy (`tracking`), or the wall time of --num-seeds seeds as seed ensembles (in this process, and as `rostrack sweep` trains them on --workers processes) against one seed (`seeds`)")
    p.add_argument("--config", default=None, help="bench learn: the run config to train (default fast); bench seeds: the config (default quick)")
    p.add_argument("--num-seeds", type=int, default=8, help="bench seeds: seeds in the ensemble (default 8)")
    p.add_argument("--repeats", type=int, default=2, help="bench seeds: timings of each, in turns; the fastest counts (default 2)")
    p.add_argument("--workers", type=int, default=None, help="bench seeds: also time the seeds as `rostrack sweep --workers W` trains them, W ensembles in W processes (default: the machine's cores; 1: only the one-process ensemble)")
    p.add_argument("--process-backend", action="store_true", help="bench seeds: also time the seeds one per process, --workers at a time (`sweep --backend process`, the way before seed ensembles)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="bench learn: override a config value; bench tracking: an env.KEY=VALUE override of every row's env (repeatable)")
    p.add_argument("--minutes", type=float, default=30.0, help="bench learn: training wall-time budget (default 30)")
    p.add_argument("--eval-every", type=float, default=5.0, help="bench learn: minutes of training between evaluations (default 5)")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes (bench learn: default 100; tracking: 1000; estimators' particle curve: 300); bench seeds: training episodes per seed (default 300)")
    p.add_argument("--presets", default="static,easy,medium,hard,expert", help="bench tracking: comma-separated target presets ('static' for none)")
    p.add_argument("--estimators", default="ls,ekf,pf", help="bench tracking: comma-separated estimators")
    p.add_argument("--paths", default="predefined", help="bench tracking: comma-separated policies: baselines, shipped policies or run folders")
    p.add_argument("--populations", default="1x1", help="bench tracking: comma-separated trackers x targets, e.g. 1x1,3x3")
    p.add_argument("--noise-m", type=float, default=1.0, help="bench tracking: range noise sigma in metres (default 1)")
    p.add_argument("--reference", default=None, metavar="ESTIMATOR:PATH", help="bench tracking: the row every other row is compared with, per preset and population (default: the first estimator and path)")
    p.add_argument("--learner", choices=("ours", "sb3", "both"), default="ours", help="bench learn: our learner (default), Stable-Baselines3's SAC on the Gymnasium face for the same budget (bench extra), or both")
    p.add_argument("--save-dir", default=None, help="bench learn: keep the policy of every row in this folder")
    p.add_argument("--quick", action="store_true", help="short timings, small batches (for a smoke test)")
    p.add_argument("--no-learners", action="store_true", help="skip the learner table")
    p.add_argument("--out", default=None, help="also write the tables to this markdown file")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("reproduce", help="the main job: evaluate the shipped policies and baselines, write runs/reproduce/report.md", description="Evaluate the shipped trained policies and the baselines with the paper's protocol; write report.md with the tables and the figures (Figs. 2-7). --retrain trains them again first.")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes (default 100, the paper's)")
    p.add_argument("--out", default="runs/reproduce", help="report folder (default runs/reproduce)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report folder")
    p.add_argument("--retrain", action="store_true", help="train the shipped policies again from scratch (their recorded configs: seed and episodes, or the 30-minute budget of the fast one; about 40 min on 2 cores) and evaluate those")
    p.add_argument("--bootstrap-reps", type=int, default=2000)
    p.add_argument("--study-episodes", type=int, default=None, help="episodes per cell of the loop-radius study (default: min(episodes, 50))")
    p.add_argument("--workers", type=int, default=None, help="parallel training runs with --retrain (default: CPU count)")
    p.add_argument("--beyond-episodes", type=int, default=1000, help="paired episodes per population of the 'beyond the paper' part (moving targets, teams; default 1000; 0 skips it)")
    p.add_argument("--large-episodes", type=int, default=1000, help="paired episodes of the large set on which every claim's comparison is also made (default 1000; smaller only for a quick test)")
    p.add_argument("--learner-runs", default=None, metavar="DIR", help="the --out-dir of an algorithm_comparison sweep: adds the algorithm comparison's verdicts (section V-B) to the report")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("plot", help="draw one of the paper's figures", description="Draw one figure (PNG and SVG).")
    psub = p.add_subparsers(dest="figure", metavar="FIGURE", parser_class=_Parser)
    psub.required = True
    q = psub.add_parser("training", help="training curves: rolling reward mean/SD and estimate error (Figs. 2, 3)")
    q.add_argument("runs", nargs="+", help="run folders (with metrics.jsonl)")
    q.add_argument("--group", action="append", default=[], metavar="TITLE=RUN1,RUN2", help="one panel column per group (default: all runs in one)")
    q.add_argument("--reward-window", type=int, default=None, help="label the reward curves with this rolling window (default: each run's [algo] reward_window)")
    q.add_argument("--error-window", type=int, default=None, help="label the error curves with this rolling window (default: each run's [algo] error_window)")
    q.add_argument("--out", required=True, help="output stem (writes STEM.png and STEM.svg)")
    q.set_defaults(func=cmd_plot_training)
    q = psub.add_parser("trajectories", help="one episode per policy with the estimates (Fig. 4)")
    q.add_argument("policies", nargs="+", help=POLICY_HELP)
    q.add_argument("--seed", type=seed_arg, default=EVAL_SEED)
    q.add_argument("--steps", type=int, default=200)
    q.add_argument("--config", default=None)
    q.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    q.add_argument("--own-env", action="store_true", help="run each policy on its own training env (as Fig. 6)")
    q.add_argument("--share-axes", action="store_true", help="the same limits in every panel, so loop sizes compare (as Fig. 6)")
    q.add_argument("--out", required=True, help="output stem")
    q.set_defaults(func=cmd_plot_trajectories)
    q = psub.add_parser("loop-radius", help="LS error against the loop radius, 30 vs 300 points, 200 m depth (Fig. 5)")
    q.add_argument("--depth", type=float, default=200.0, help="target depth in metres")
    q.add_argument("--episodes", type=int, default=100)
    q.add_argument("--radii", default=None, help="comma-separated radii in metres (default 110..1000)")
    q.add_argument("--windows", default="30,300", help="LS windows (points), comma-separated")
    q.add_argument("--out", required=True, help="output stem")
    q.set_defaults(func=cmd_plot_loop_radius)
    q = psub.add_parser("depth", help="trajectories of agents trained at different depths, each on its own env, on one scale (Fig. 6)")
    q.add_argument("policies", nargs="+", help="e.g. saca-test2b-15m saca-depth200")
    q.add_argument("--seed", type=seed_arg, default=EVAL_SEED)
    q.add_argument("--steps", type=int, default=200)
    q.add_argument("--out", required=True, help="output stem")
    q.set_defaults(func=cmd_plot_depth)
    q = psub.add_parser("errors", help="error per step, IQM and spread, from saved errors (Fig. 7)")
    q.add_argument("inputs", nargs="+", help="errors_*.npy files (from --save-errors or compare) or folders holding them")
    q.add_argument("--linear", action="store_true", help="linear y axis")
    q.add_argument("--out", required=True, help="output stem")
    q.set_defaults(func=cmd_plot_errors)

    p = sub.add_parser("ship", help="copy a finished run into experiments/checkpoints/<name> (a shipped policy)", description="Copy config.toml, provenance.json, metrics.jsonl, checkpoints/final.pt and eval/ of a finished run into experiments/checkpoints/NAME, with TRAINED.md (command, seed, episodes, wall time). The run is checked first (provenance says it finished and agrees with config.toml and an intact final.pt); the copy is renamed into place, so a shipped policy is never half-copied.")
    p.add_argument("run", help="a finished run folder")
    p.add_argument("--name", required=True, help="shipped policy name, e.g. saca-test2b-15m")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_ship)

    p = sub.add_parser("configs", help="list the shipped configs and policies")
    p.set_defaults(func=cmd_configs)
    return parser


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("rostrack")
    except Exception:  # not installed
        return "0+unknown"


# --------------------------------------------------------------------------- subcommands
def cmd_train(args: argparse.Namespace) -> int:
    from experiments import training
    from experiments.config import load_config, train_command

    cfg = load_config(args.config, args.sets)
    if args.out_dir:
        cfg = cfg.replace_sections(run={"out_dir": args.out_dir})
    command = train_command(args.config, args.sets, args.out_dir)
    result = training.train_run(
        cfg, resume=args.resume, overwrite=args.overwrite, progress=None if args.quiet else _info, command=command, handle_signals=True,
    )
    print(result["run_dir"])
    return 0


def _reference(text: str | None) -> str | bool | None:
    """--reference: None -> the config's [eval] baseline; 'none' -> False (no reference)."""
    if text is not None and text.lower() == "none":
        return False
    return text


def _eval_common(args: argparse.Namespace) -> None:
    for name in ("episodes", "steps", "bootstrap_reps"):
        _positive("--" + name.replace("_", "-"), getattr(args, name, None))


def cmd_evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from experiments import compare, reporting
    from experiments.paths import ensure_parent_writable

    _eval_common(args)
    save = ensure_parent_writable(args.save_errors, "--save-errors file") if args.save_errors else None
    if save is not None and save.suffix != ".npy":
        raise UserError(f"--save-errors {save}: expected a .npy path")
    out = Path(args.out) if args.out else None
    # As `compare`: --out is written into a hidden folder beside it and renamed into place at the
    # end, so an interrupted evaluation leaves nothing half-written that blocks the retry.
    staged = compare.staged_output_dir(out, overwrite=args.overwrite, what="--out folder") if out else contextlib.nullcontext()
    with staged as staging:
        summary = compare.compare(
            [args.policy], staging, config_path=args.config, overrides=args.sets, episodes=args.episodes,
            steps=args.steps, seed=args.seed, reference=_reference(args.reference),
            reps=args.bootstrap_reps, record=1 if out else 0, title=f"Evaluation of {args.policy}", progress=_info,
            final_dir=out,
        )
    results = summary.pop("_results")
    target = results[0]
    if save is not None:
        np.save(save, target.errors)
        _info(f"wrote {save} ({target.errors.shape[0]} episodes x {target.errors.shape[1]} steps, metres)")
    if args.json:
        import json

        print(json.dumps(reporting.to_jsonable(summary), indent=2))
    else:
        print(reporting.summary_tables(summary))
    if out is not None:
        _info(f"wrote {out / 'report.md'}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from experiments import compare, reporting

    _eval_common(args)
    specs = compare.resolve_policies(args.policies)  # NAME=PATH or plain; unique names
    if args.out is None:
        safe = "-vs-".join(s.name for s in specs)[:120]
        args.out = str(Path("runs") / "compare" / safe)
    out = Path(args.out)
    # Written into a hidden folder beside --out and renamed into place at the end: a failed
    # comparison leaves nothing that blocks the retry.
    with compare.staged_output_dir(out, overwrite=args.overwrite, what="report folder") as staging:
        summary = compare.compare(
            specs, staging, config_path=args.config, overrides=args.sets, episodes=args.episodes,
            steps=args.steps, seed=args.seed, reference=_reference(args.reference),
            reps=args.bootstrap_reps, record=1, title=args.title, progress=_info, final_dir=out, announce_protocol=True,
        )
    summary.pop("_results")
    print(reporting.summary_tables(summary))
    _info(f"wrote {out / 'report.md'}")
    return 0


def cmd_compare_learners(args: argparse.Namespace) -> int:
    from experiments import compare, learner_comparison

    _eval_common(args)
    out = Path(args.out or Path("runs") / "compare-learners")
    with compare.staged_output_dir(out, overwrite=args.overwrite, what="report folder") as staging:
        summary = learner_comparison.compare_learners(args.runs, staging, episodes=args.episodes, reps=args.bootstrap_reps, progress=_info)
    for claim in summary["claims"]:
        print(f"{claim['verdict']}: {claim['claim']}")
    _info(f"wrote {out / 'report.md'}")
    return 0


def _env_for(spec: Any, config_path: str | None, sets: Sequence[str]) -> Any:
    from experiments.compare import eval_run_config

    return eval_run_config([spec], config_path, sets)


def cmd_render(args: argparse.Namespace) -> int:
    from experiments import render
    from experiments.policies import resolve_policy

    _positive("--steps", args.steps)
    if not args.fps > 0:
        raise UserError(f"--fps must be > 0, got {args.fps}")
    out = render.check_output(args.out)
    spec = resolve_policy(args.policy)
    cfg = _env_for(spec, args.config, args.sets)
    env = cfg.env if args.size is None else cfg.env.replace(render_size_px=args.size)
    if args.zoom is not None and not args.zoom > 0:
        raise UserError(f"--zoom must be > 0, got {args.zoom}")
    frames, info = render.episode_frames(spec.make(env), env, seed=args.seed, steps=args.steps, view=args.view, zoom=args.zoom)
    render.write_video(frames, out, fps=args.fps)
    _info(f"{spec.name}: {info['steps']} steps ({info['ended']}), final error {info['final_error_m']:.2f} m, {info['view']} camera")
    print(out)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from experiments import sweep

    seeds = parse_seeds(args.seeds)
    if args.workers is not None:
        _positive("--workers", args.workers)
    result = sweep.run_sweep(
        args.config, seeds=seeds, grid=args.grid, overrides=args.sets, workers=args.workers,
        backend=args.backend, out_dir=args.out_dir, overwrite=args.overwrite, dry_run=args.dry_run, progress=_info,
        resume=args.resume,
    )
    if result.get("report"):
        print(result["report"])
    return 0


def _choices(text: str, flag: str, allowed: Sequence[str]) -> list[str]:
    """The comma-separated names of ``text``, each one of ``allowed``, else a one-line error."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    bad = [name for name in names if name not in allowed]
    if bad:
        raise UserError(f"{flag} {bad} unknown; allowed: {', '.join(allowed)}")
    return names


def _policy_names(text: str, flag: str) -> list[str]:
    """Comma-separated policies: baseline names, shipped policies or run folders (each checked)."""
    from experiments.policies import resolve_policy

    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise UserError(f"{flag} is empty; allowed: baselines ({', '.join(BASELINES)}), shipped policies or run folders")
    for name in names:
        if name not in BASELINES:
            resolve_policy(name)  # a one-line UserError if it is none of them
    return names


def _bench_tracking(args: argparse.Namespace) -> str:
    """`bench estimators` and `bench tracking` (experiments.tracking_bench)."""
    from experiments import tracking_bench
    from rostrack_mpe.config import TARGET_PRESETS
    from rostrack_mpe.estimators import ESTIMATORS

    if args.episodes is not None and args.episodes < 1:
        raise UserError(f"--episodes={args.episodes} is invalid; allowed: an integer >= 1")
    if args.what == "estimators":
        quick = args.quick
        speed = tracking_bench.speed_table(0.05 if quick else 1.0, (64,) if quick else tracking_bench.SPEED_BATCHES, (250, 1000) if quick else tracking_bench.PARTICLE_COUNTS)
        _info(speed)
        curve = tracking_bench.particle_curve((250, 1000) if quick else tracking_bench.PARTICLE_COUNTS, episodes=args.episodes or (20 if quick else 300), min_time_s=0.05 if quick else 1.0)
        shared = tracking_bench.shared_cores_table((1, 2) if quick else (1, 2, 3), min_time_s=0.2 if quick else 3.0)
        return f"## Estimator speed\n\n{speed}\n## Particles vs error vs speed\n\n{curve}\n## Processes that share the cores\n\n{shared}"
    presets = _choices(args.presets, "--presets", ("static", *TARGET_PRESETS))
    estimators = _choices(args.estimators, "--estimators", tuple(ESTIMATORS))
    paths = _policy_names(args.paths, "--paths")
    reference = None
    if args.reference is not None:
        reference = tuple(part.strip() for part in args.reference.split(":"))
        if len(reference) != 2 or reference[0] not in estimators or reference[1] not in paths:
            raise UserError(f"--reference {args.reference!r} is invalid; allowed: ESTIMATOR:PATH from --estimators and --paths")
    populations = []
    for item in args.populations.split(","):
        try:
            n, m = (int(v) for v in item.lower().split("x"))
        except ValueError:
            raise UserError(f"--populations {item!r} is invalid; allowed: trackers x targets such as 1x1 or 3x3") from None
        populations.append((n, m))
    if not (0.0 <= args.noise_m < math.inf):
        raise UserError(f"--noise-m={args.noise_m} is invalid; allowed: a finite number >= 0")
    from experiments.config import parse_override
    from rostrack_mpe import TrackingConfig

    overrides = {}
    for item in args.set:
        parts, value = parse_override(item)
        if parts[0] != "env" or len(parts) != 2:
            raise UserError(f"--set {item!r}: bench tracking takes env.KEY=VALUE overrides only")
        overrides[parts[1]] = value
    try:
        TrackingConfig.from_dict(overrides)
    except ValueError as exc:
        raise UserError(f"--set: {exc}") from None
    table, _ = tracking_bench.accuracy_table(
        [None if p == "static" else p for p in presets], estimators, paths, populations,
        episodes=args.episodes or 1000, range_noise_m=args.noise_m, overrides=overrides, reference=reference,
        on_row=_info,
    )  # fmt: skip
    sets = "".join(f" --set '{item}'" for item in args.set) + (f" --reference {args.reference}" if args.reference else "")
    return f"## Moving-target accuracy\n\nCommand: `rostrack bench tracking --presets {args.presets} --estimators {args.estimators} --paths {args.paths} --populations {args.populations} --noise-m {args.noise_m:g} --episodes {args.episodes or 1000}{sets}`.\n\n{table}"


def _bench_seeds(args: argparse.Namespace) -> str:
    """`bench seeds` (experiments.seed_bench): --num-seeds seeds as one ensemble against one seed."""
    from experiments import seed_bench
    from experiments.config import load_config

    episodes = 300 if args.episodes is None else args.episodes
    if args.num_seeds < 2:
        raise UserError(f"--num-seeds={args.num_seeds} is invalid; allowed: an integer >= 2")
    _positive("--episodes", episodes)
    _positive("--repeats", args.repeats)
    config = args.config or "quick"
    cfg = load_config(config, overrides=args.set)
    workers = args.workers if args.workers is not None else os.cpu_count() or 1
    _positive("--workers", workers)
    if args.process_backend and workers < 2:
        raise UserError(f"--process-backend needs --workers >= 2; got --workers {workers}")
    table, numbers = seed_bench.run(cfg, args.num_seeds, episodes, args.repeats, workers, args.process_backend)
    sets = "".join(f" --set {item}" for item in args.set)
    text = (
        f"## Seeds as an ensemble axis\n\nCommand: `rostrack bench seeds --config {config} --num-seeds {args.num_seeds} "
        f"--episodes {episodes} --repeats {args.repeats} --workers {workers}{' --process-backend' if args.process_backend else ''}{sets}`.\n\n{table}\n"
    )
    print(text)
    return text


def cmd_bench(args: argparse.Namespace) -> int:
    from experiments import bench

    out = None
    if args.out:
        from experiments.paths import ensure_parent_writable

        out = ensure_parent_writable(args.out, "--out file")
    if args.what == "learn":
        from experiments import learning_bench
        from experiments.config import load_config

        if not (0 < args.minutes < math.inf and 0 < args.eval_every < math.inf) or args.episodes < 1:
            raise UserError("--minutes and --eval-every must be finite numbers > 0 and --episodes an integer >= 1")
        cfg = load_config(args.config or "fast", overrides=args.set)
        text = learning_bench.run(cfg, args.minutes, args.eval_every, episodes=args.episodes or 100, learners=args.learner, save_dir=args.save_dir)
    elif args.what in ("estimators", "tracking"):
        text = _bench_tracking(args)
        print(text)  # the rows went to stderr as they were measured; here every table, comparisons included
    elif args.what == "seeds":
        text = _bench_seeds(args)
    else:
        text = bench.run_bench(quick=args.quick, learners=not args.no_learners)
        print(text)  # bench learn prints its rows as they are measured
    if out is not None:
        out.write_text(text, encoding="utf-8")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from experiments import reproduce

    _positive("--episodes", args.episodes)
    _positive("--bootstrap-reps", args.bootstrap_reps)
    _positive("--large-episodes", args.large_episodes)
    if args.beyond_episodes < 0:
        raise UserError(f"--beyond-episodes={args.beyond_episodes} is invalid; allowed: an integer >= 0 (0 skips the part)")
    report = reproduce.reproduce(
        out=args.out, episodes=args.episodes, overwrite=args.overwrite, retrain=args.retrain,
        reps=args.bootstrap_reps, study_episodes=args.study_episodes, workers=args.workers, progress=_info,
        beyond_episodes=args.beyond_episodes, large_episodes=args.large_episodes, learner_runs=args.learner_runs,
    )
    import json
    from pathlib import Path

    out = Path(args.out)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    for line in reproduce.claim_lines(summary):
        print(line)
    print(f"report: {out / 'report.md'} ({len(report.splitlines())} lines; figures in {out / 'figures'})")
    return 0


def cmd_plot_training(args: argparse.Namespace) -> int:
    from experiments import plots, training
    from experiments.learners import learner_config

    runs = {}
    windows = {}
    for folder in args.runs:
        name, data, cfg = training.read_metrics(folder)
        if name in runs:
            raise UserError(f"two run folders are named {name!r}; plot training keys runs by folder name")
        runs[name] = data
        windows[name] = learner_config(cfg) if cfg is not None else None
    groups = None
    if args.group:
        groups = {}
        for item in args.group:
            if "=" not in item:
                raise UserError(f"--group {item!r}: expected TITLE=RUN1,RUN2")
            title, names = item.split("=", 1)
            members = [Path(n).name for n in names.split(",") if n]
            unknown = [n for n in members if n not in runs]
            if unknown:
                raise UserError(f"--group {item!r}: unknown runs {unknown}; allowed: {', '.join(runs)}")
            groups[title] = members
    # each run's own logging windows label its curves (a run without its config.toml: the defaults)
    reward_window = args.reward_window or {n: w.reward_window if w else 1000 for n, w in windows.items()}
    error_window = args.error_window or {n: w.error_window if w else 100 for n, w in windows.items()}
    files = plots.training_curves(runs, _stem(args.out), reward_window, error_window, groups)
    print("\n".join(files))
    return 0


def _stem(out: str) -> Path:
    from experiments.paths import ensure_parent_writable

    path = ensure_parent_writable(out, "figure")
    return path.with_suffix("") if path.suffix in (".png", ".svg") else path


def cmd_plot_trajectories(args: argparse.Namespace) -> int:
    from experiments import plots
    from experiments.compare import eval_run_config, resolve_policies
    from experiments.evaluation import evaluate_policy

    _positive("--steps", args.steps)
    stem = _stem(args.out)
    specs = resolve_policies(args.policies)  # NAME=PATH or plain; unique names
    common = eval_run_config(specs, args.config, args.sets)
    panels = {}
    for spec in specs:
        env = (spec.env_config or common.env) if args.own_env else common.env
        res = evaluate_policy(spec.make(env), env, episodes=1, steps=args.steps, seed=args.seed, record=1, name=spec.name)
        title = f"{spec.name} (depth {env.depth_m:g} m)" if args.own_env else spec.name
        panels[f"{title}: final error {res.errors[0, -1]:.2f} m"] = res.trajectories
    print("\n".join(plots.trajectories(panels, stem, share_axes=args.share_axes)))
    return 0


def cmd_plot_depth(args: argparse.Namespace) -> int:
    args.config, args.sets, args.own_env, args.share_axes = None, [], True, True
    return cmd_plot_trajectories(args)


def cmd_plot_loop_radius(args: argparse.Namespace) -> int:
    from experiments import plots, studies

    _positive("--episodes", args.episodes)
    stem = _stem(args.out)
    try:
        radii = [float(r) for r in args.radii.split(",")] if args.radii else list(studies.DEFAULT_RADII_M)
        windows = [int(w) for w in args.windows.split(",")]
    except ValueError:
        raise UserError("--radii and --windows take comma-separated numbers, e.g. --radii 110,200,400 --windows 30,300") from None
    study = studies.loop_radius_study(radii_m=radii, windows=windows, depth_m=args.depth, episodes=args.episodes)
    print(study.table())
    print("\n".join(plots.loop_radius(study, stem)))
    return 0


def cmd_plot_errors(args: argparse.Namespace) -> int:
    import numpy as np

    from experiments import plots

    stem = _stem(args.out)
    errors = {}
    for item in args.inputs:
        path = Path(item)
        files = sorted(path.glob("errors_*.npy")) if path.is_dir() else [path]
        if not files:
            raise UserError(f"{path}: no errors_*.npy in this folder")
        for f in files:
            try:
                arr = np.load(f)
            except (OSError, ValueError) as exc:
                raise UserError(f"{f}: cannot read as .npy: {exc}") from None
            if arr.ndim != 2:
                raise UserError(f"{f}: expected an [episodes, steps] array, got shape {arr.shape}")
            name = f.stem[len("errors_"):] if f.stem.startswith("errors_") else f.stem
            errors[name] = arr
    print("\n".join(plots.error_per_step(errors, stem, log=not args.linear)))
    return 0


def cmd_ship(args: argparse.Namespace) -> int:
    from experiments.reproduce import ship_run
    from experiments.config import _check_name

    _check_name(args.name, "--name")
    print(ship_run(args.run, args.name, overwrite=args.overwrite))
    return 0


def cmd_configs(args: argparse.Namespace) -> int:
    from experiments.config import CONFIG_DIR, shipped_configs
    from experiments.policies import SHIPPED_DIR, shipped_policies

    print(f"configs ({CONFIG_DIR}):")
    for name in shipped_configs():
        print(f"  {name}")
    print(f"shipped policies ({SHIPPED_DIR}):")
    for name in shipped_policies() or ["(none)"]:
        print(f"  {name}")
    print(f"baselines: {BASELINE_HELP}")
    return 0


# --------------------------------------------------------------------------- entry point
def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = os.environ.get("ROSTRACK_DEBUG", "") not in ("", "0")
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        if debug:
            raise
        return _fail(str(exc), exc.exit_code)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        if debug:
            raise
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        return _fail(f"{exc.strerror or exc}{where}", 2)
    except ValueError as exc:
        if debug:
            raise
        return _fail(str(exc), 2)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)


def _fail(message: str, code: int) -> int:
    one_line = " ".join(message.split())
    sys.stderr.write(f"{PROG}: error: {one_line}\n")
    return code


if __name__ == "__main__":
    raise SystemExit(main())

"""The "beyond the paper" part of ``rostrack reproduce`` (issue 11): moving targets and teams.

1. **One tracker, one moving target**: the medium preset (speed U(0.2, 0.5) x the vehicle's, a new
   heading every U(35, 100) steps), the particle filter; the predefined path, the lead path, the
   ``predefined-truth`` diagnostic (the circle flown around the true target, which no vehicle can
   fly: it bounds what following a better centre could gain) and every shipped policy with
   ``moving`` in its name.
2. **Teams**: the medium preset with N trackers x M targets, the particle filter; the assignment
   path and every shipped policy with ``3x3`` in its name, on 3 x 3 (the size it was trained on)
   and on 2 x 2, 4 x 4 and 5 x 5 without retraining.

Each population is one ``tracking_bench.accuracy_table`` (the same paired episodes for every
policy, steady-state IQMs, steps 3-75, lost targets, and every policy against the classical
reference under both IQMs and three probabilities of improvement), an error-per-step figure and
the trajectories of the first episode with the estimates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from experiments.policies import shipped_policies

SINGLE_PATHS = ("predefined", "lead", "predefined-truth")
TEAM_PATHS = ("assignment",)
TEAM_POPULATIONS = ((3, 3), (2, 2), (4, 4), (5, 5))
PRESET = "medium"
ESTIMATOR = "pf"


def shipped_matching(fragment: str) -> list[str]:
    """Shipped policies whose folder name contains ``fragment``."""
    return [name for name in shipped_policies() if fragment in name]


def _trajectory_panels(paths: list[str], config: Any) -> dict[str, dict]:
    """The first evaluation episode of each path, recorded."""
    from experiments.evaluation import evaluate_policy
    from experiments.policies import resolve_policy

    panels = {}
    for path in paths:
        result = evaluate_policy(resolve_policy(path).make(config), config, episodes=1, steps=200, record=1, name=path)
        panels[f"{path}: {result.errors[0, -1]:.1f} m at step 200"] = result.trajectories
    return panels


def beyond_the_paper(out: Path, episodes: int = 1000, progress: Callable[[str], None] = print) -> tuple[str, dict[str, Any]]:
    """Run both parts into ``out/figures``; returns the report's markdown section and its data."""
    from experiments import plots, tracking_bench
    from rostrack_mpe import TrackingConfig

    figures = out / "figures"
    populations = [((1, 1), [*SINGLE_PATHS, *shipped_matching("moving")], "predefined")]
    team_paths = [*TEAM_PATHS, *shipped_matching("3x3")]
    populations += [(population, team_paths, "assignment") for population in TEAM_POPULATIONS]
    sections = [
        "## Beyond the paper: moving targets and teams",
        "",
        f"Target preset `{PRESET}`, estimator `{ESTIMATOR}`, range noise sigma 1 m, {episodes} paired episodes per "
        "population. `predefined-truth` is a diagnostic, not a controller: the predefined circle flown around "
        "the true target. Learned policies: the shipped policies with `moving` (one tracker) or `3x3` (teams, "
        "trained on 3 x 3 only) in their names.",
        "",
    ]
    data: dict[str, Any] = {"episodes": episodes, "preset": PRESET, "estimator": ESTIMATOR, "populations": {}}
    for (n, m), paths, reference in populations:
        label = f"{n}x{m}"
        progress(f"beyond the paper, {n} x {m}: {', '.join(paths)} on {episodes} episodes")
        table, rows = tracking_bench.accuracy_table(
            [PRESET], [ESTIMATOR], paths, populations=[(n, m)], episodes=episodes, reference=(ESTIMATOR, reference),
            on_row=progress,
        )
        config = TrackingConfig(target_preset=PRESET, estimator=ESTIMATOR, num_trackers=n, num_targets=m)
        error_figure = plots.error_per_step(
            {row["path"]: row["errors"] for row in rows}, figures / f"beyond_errors_{label}",
            title=f"{n} tracker(s) x {m} target(s), {PRESET}, {ESTIMATOR}: {episodes} paired episodes",
        )
        trajectory_figure = plots.trajectories(_trajectory_panels(paths, config), figures / f"beyond_trajectories_{label}")
        links = [f"[{Path(f).name}]({Path(f).relative_to(out)})" for f in error_figure + trajectory_figure if f.endswith(".png")]
        sections += [f"### {n} x {m}", "", table, f"Figures: {', '.join(links)}.", ""]
        data["populations"][label] = {
            "reference": reference,
            "rows": [{k: v for k, v in row.items() if k != "errors"} for row in rows],
            "figures": error_figure + trajectory_figure,
        }
    return "\n".join(sections) + "\n", data

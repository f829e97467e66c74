"""The paper's figures, drawn headless with matplotlib (Agg) and written as PNG and SVG.

- ``training_curves``: episode reward, rolling mean and SD, and the rolling estimate error
  (paper Figs. 2 and 3), one panel column per group of runs (e.g. Test 1 / 2a / 2b); the axis
  labels give each run's own rolling window;
- ``trajectories``: one episode per policy: tracker positions (blue dots, one per update, a ring at
  the start), estimates (red squares) and the true target (Fig. 4; with depth titles and
  ``share_axes=True``, so that loop sizes compare, Fig. 6);
- ``loop_radius``: LS error against the loop radius at 200 m depth, 30 vs 300 points (Fig. 5);
- ``error_per_step``: per-step IQM over episodes with an interquartile band (25-75% of episodes),
  every policy in the legend, the evaluation windows' edges labelled (Fig. 7).

Every function returns the list of files it wrote (``<stem>.png``, ``<stem>.svg``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments import metrics  # noqa: E402

COLOURS = {
    "predefined": "#444444",
    "reference-orbit": "#8c564b",
    "reference-orbit-clipped": "#c49c94",
    "straight": "#bcbd22",
}
CYCLE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#e377c2"]


def _colour(name: str, i: int) -> str:
    return COLOURS.get(name, CYCLE[i % len(CYCLE)])


def save(fig: Any, stem: str | Path) -> list[str]:
    """Write ``stem.png`` (150 dpi) and ``stem.svg``; close the figure."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    files = []
    for ext, kw in ((".png", {"dpi": 150}), (".svg", {})):
        path = stem.with_suffix(ext)
        fig.savefig(path, bbox_inches="tight", **kw)
        files.append(str(path))
    plt.close(fig)
    return files


# --------------------------------------------------------------------------- Figs. 2 and 3
def _window_of(window: int | Mapping[str, int], name: str) -> int:
    return int(window[name]) if isinstance(window, Mapping) else int(window)


def _window_label(window: int | Mapping[str, int], names: Sequence[str]) -> str:
    """"rolling 1000" when every run of the panel has that window, else "rolling: a 200, b 1000"."""
    sizes = {n: _window_of(window, n) for n in names}
    if len(set(sizes.values())) <= 1:
        return f"rolling {next(iter(sizes.values()), '?')}"
    return "rolling: " + ", ".join(f"{n} {w}" for n, w in sizes.items())


def training_curves(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    stem: str | Path,
    reward_window: int | Mapping[str, int] = 1000,
    error_window: int | Mapping[str, int] = 100,
    groups: Mapping[str, Sequence[str]] | None = None,
) -> list[str]:
    """Rolling reward (mean and SD band) and rolling estimate error per episode.

    ``runs[name]`` holds ``episode``, ``reward_mean``, ``reward_std`` and ``error_m``, already
    windowed by the learner's logger (``training.read_metrics``); the windows (one for all runs, or
    one per run name) only label the axes, and runs of one panel with different windows say so.
    ``groups`` maps a panel title (e.g. "Test 2b") to run names; default one panel.
    """
    groups = dict(groups) if groups else {"": list(runs)}
    cols = len(groups)
    fig, axes = plt.subplots(2, cols, figsize=(4.8 * cols, 6.4), squeeze=False, sharex="col")
    for c, (title, names) in enumerate(groups.items()):
        ax_r, ax_e = axes[0, c], axes[1, c]
        for i, name in enumerate(names):
            data = runs[name]
            ep = np.asarray(data["episode"])
            mean, sd = np.asarray(data["reward_mean"]), np.asarray(data["reward_std"])
            err_mean = np.asarray(data["error_m"])
            colour = _colour(name, i)
            ax_r.plot(ep, mean, color=colour, label=name, lw=1.2)
            ax_r.fill_between(ep, mean - sd, mean + sd, color=colour, alpha=0.18, lw=0)
            ax_e.plot(ep, err_mean, color=colour, label=name, lw=1.2)
        ax_r.set_title(title or "training")
        ax_r.set_ylabel(f"episode reward ({_window_label(reward_window, names)})", fontsize=9)
        ax_e.set_ylabel(f"estimate error, m ({_window_label(error_window, names)})", fontsize=9)
        ax_e.set_xlabel("episode")
        ax_e.set_yscale("log")
        ax_r.grid(alpha=0.3)
        ax_e.grid(alpha=0.3, which="both")
        ax_r.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, stem)


# --------------------------------------------------------------------------- Figs. 4 and 6
def trajectories(
    panels: Mapping[str, Mapping[str, np.ndarray]],
    stem: str | Path,
    episode: int = 0,
    steps: int | None = None,
    share_axes: bool = False,
) -> list[str]:
    """One panel per entry: ``panels[title]`` holds ``tracker [E,T+1,N,2]``, ``estimate``,
    ``target`` ``[E,T+1,M,2]`` and ``has_estimate [E,T+1,M]`` (km), as recorded by
    ``evaluate_policy(..., record=k)``.

    ``share_axes``: every panel gets the same square limits (all panels' trackers, targets and
    estimates with a 5% margin), so sizes compare across panels (Fig. 6's loops); otherwise each
    panel is fitted to its own data."""
    cols = len(panels)
    fig, axes = plt.subplots(1, cols, figsize=(4.4 * cols, 4.4), squeeze=False)
    extents = []
    for c, (title, traj) in enumerate(panels.items()):
        ax = axes[0, c]
        tracker = np.asarray(traj["tracker"])[episode]
        estimate = np.asarray(traj["estimate"])[episode]
        target = np.asarray(traj["target"])[episode]
        known = np.asarray(traj["has_estimate"])[episode]
        end = tracker.shape[0] if steps is None else min(steps + 1, tracker.shape[0])
        for n in range(tracker.shape[1]):
            ax.plot(tracker[:end, n, 0], tracker[:end, n, 1], "-", color="#1f77b4", lw=0.5, alpha=0.5)
            ax.plot(tracker[:end, n, 0], tracker[:end, n, 1], ".", color="#1f77b4", ms=3, label="tracker" if n == 0 else None)
            ax.plot(tracker[0, n, 0], tracker[0, n, 1], "o", mfc="none", color="#1f77b4", ms=7, label="start" if n == 0 else None)
        for m in range(target.shape[1]):
            k = known[:end, m]
            ax.plot(estimate[:end][k, m, 0], estimate[:end][k, m, 1], "s", mfc="none", color="#d62728", ms=3,
                    label="estimate" if m == 0 else None)
            ax.plot(target[:end, m, 0], target[:end, m, 1], "-", color="k", lw=0.8)
            ax.plot(target[end - 1, m, 0], target[end - 1, m, 1], "*", color="k", ms=10, label="target" if m == 0 else None)
        seen = [tracker[:end].reshape(-1, 2), target[:end].reshape(-1, 2), estimate[:end][known[:end]].reshape(-1, 2)]
        seen = np.concatenate(seen)
        seen = seen[np.isfinite(seen).all(axis=1)]
        if len(seen):
            extents.append((seen.min(axis=0), seen.max(axis=0)))
        ax.set_aspect("equal", adjustable="box" if share_axes else "datalim")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
        ax.grid(alpha=0.3)
        if c == 0:
            ax.legend(fontsize=8, loc="best")
    if share_axes and extents:
        lo = np.min([e[0] for e in extents], axis=0)
        hi = np.max([e[1] for e in extents], axis=0)
        centre, half = 0.5 * (lo + hi), max(0.525 * float(np.max(hi - lo)), 0.01)
        for ax in axes[0]:
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
    fig.tight_layout()
    return save(fig, stem)


# --------------------------------------------------------------------------- Fig. 5
def loop_radius(study: Any, stem: str | Path) -> list[str]:
    """Error against loop radius, one line (with CI band) per LS window."""
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    for i, w in enumerate(study.windows):
        colour = CYCLE[i % len(CYCLE)]
        ax.plot(study.radii_m, study.iqm_m[i], "o-", color=colour, label=f"{w} LS points")
        ax.fill_between(study.radii_m, study.low_m[i], study.high_m[i], color=colour, alpha=0.2, lw=0)
    ax.axvline(np.sqrt(2.0) * study.depth_m, color="grey", ls="--", lw=0.8, label=r"$\sqrt{2}\,$depth")
    ax.set_xlabel("loop radius (m)")
    ax.set_ylabel(f"estimate error IQM (m), last {study.measure_steps} of {study.steps} steps")
    ax.set_yscale("log")
    ax.set_title(f"circle around the true target, depth {study.depth_m:.0f} m, {study.episodes} episodes", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, stem)


# --------------------------------------------------------------------------- Fig. 7
def error_per_step(
    errors: Mapping[str, np.ndarray],
    stem: str | Path,
    log: bool = True,
    title: str = "",
) -> list[str]:
    """Per-step IQM over episodes with its spread, one line per policy (paper Fig. 7).

    Both panels draw the IQM with an interquartile band (25-75% of episodes), which stays apart
    where +- SD bands of skewed errors merge into one mass clipped at 0. Left (``log``): log axis,
    every step. Right: linear axis from step 3 (the first LS estimate), scaled to the settled part
    (after step 10; at most 60 m). Every policy is in the legend (policies whose line leaves the
    linear panel included); dotted lines mark the evaluation windows' edges, labelled.
    ``errors[name]`` is ``[episodes, steps]`` metres; step t (1..T) is plotted at x = t.
    """
    panels = 2 if log else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.2 * panels, 4.2), squeeze=False)
    top = 0.0
    for i, (name, err) in enumerate(errors.items()):
        err = np.asarray(err, dtype=np.float64)
        st = metrics.per_step_stats(err)
        x = np.arange(1, err.shape[1] + 1)
        colour = _colour(name, i)
        ls = "--" if name == "predefined" else "-"
        for ax in axes[0]:
            ax.plot(x, st["iqm"], color=colour, lw=1.4, label=name, ls=ls)
            ax.fill_between(x, st["q25"], st["q75"], color=colour, alpha=0.15, lw=0)
        if err.shape[1] >= 10:  # scale the linear panel to the settled part (after step 10)
            settled = np.asarray(st["q75"])[9:]
            settled = settled[np.isfinite(settled)]
            if len(settled):
                top = max(top, 1.1 * float(np.max(settled)))
    horizon = max(np.asarray(e).shape[1] for e in errors.values())
    band = "IQM, band 25-75% of episodes"
    for ax in axes[0]:
        ax.set_xlabel("step (after the t-th action)")
        ax.grid(alpha=0.3, which="both")
    if log:
        axes[0, 0].set_yscale("log")
        axes[0, 0].set_ylabel(f"estimate error (m): {band}", fontsize=9)
        axes[0, 1].set_ylabel(f"estimate error (m): {band}", fontsize=9)
        axes[0, 1].set_xlim(3, horizon)
        if top > 0:
            axes[0, 1].set_ylim(0, min(top, 60.0))
        else:
            axes[0, 1].set_ylim(bottom=0)
    else:
        axes[0, 0].set_ylabel(f"estimate error (m): {band}", fontsize=9)
        if top > 0:
            axes[0, 0].set_ylim(0, min(top, 60.0))
    for ax in axes[0]:
        _window_edges(ax, horizon)
        ax.legend(fontsize=8, loc="center right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def _window_edges(ax: Any, horizon: int) -> None:
    """Dotted lines at the summary windows' edges (``evaluation.window_steps``: steps 1-75 and
    126-200 of a 200-step episode), each labelled with the window beside it."""
    from matplotlib.transforms import blended_transform_factory

    from experiments.evaluation import window_steps

    where = blended_transform_factory(ax.transData, ax.transAxes)
    windows = list(window_steps(horizon).values())
    early_end = windows[0][1]
    edges = []
    if early_end < horizon:
        edges.append((early_end + 0.5, f"steps 1-{early_end}", "right"))
    lo, hi = windows[-1]
    if lo > early_end + 1:
        edges.append((lo - 0.5, f"steps {lo}-{hi}", "left"))
    for x, label, side in edges:
        ax.axvline(x, color="grey", lw=0.7, ls=":")
        ax.text(x + (-1.0 if side == "right" else 1.0), 0.985, label, transform=where, ha=side, va="top", fontsize=7, color="dimgrey")

"""The paper's figures, drawn headless with matplotlib (Agg) and written as PNG and SVG.

- ``training_curves``: episode reward, rolling mean and SD, and the rolling estimate error
  (paper Figs. 2 and 3), one panel column per group of runs (e.g. Test 1 / 2a / 2b);
- ``trajectories``: one episode per policy: tracker positions (blue dots, one per update),
  estimates (red squares) and the true target (Fig. 4; with depth titles, Fig. 6);
- ``loop_radius``: LS error against the loop radius at 200 m depth, 30 vs 300 points (Fig. 5);
- ``error_per_step``: per-step IQM over episodes with an SD band, learned policies against the
  predefined path (Fig. 7).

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
def training_curves(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    stem: str | Path,
    reward_window: int = 1000,
    error_window: int = 100,
    groups: Mapping[str, Sequence[str]] | None = None,
) -> list[str]:
    """Rolling reward (mean and SD band) and rolling estimate error per episode.

    ``runs[name]`` holds ``episode``, ``reward_mean``, ``reward_std`` and ``error_m``, already
    windowed by the learner's logger (``training.read_metrics``); the windows only label the axes.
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
        ax_r.set_ylabel(f"episode reward (rolling {reward_window})")
        ax_e.set_ylabel(f"estimate error, m (rolling {error_window})")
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
) -> list[str]:
    """One panel per entry: ``panels[title]`` holds ``tracker [E,T+1,N,2]``, ``estimate``,
    ``target`` ``[E,T+1,M,2]`` and ``has_estimate [E,T+1,M]`` (km), as recorded by
    ``evaluate_policy(..., record=k)``."""
    cols = len(panels)
    fig, axes = plt.subplots(1, cols, figsize=(4.4 * cols, 4.4), squeeze=False)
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
            ax.plot(tracker[0, n, 0], tracker[0, n, 1], "o", mfc="none", color="#1f77b4", ms=7)
        for m in range(target.shape[1]):
            k = known[:end, m]
            ax.plot(estimate[:end][k, m, 0], estimate[:end][k, m, 1], "s", mfc="none", color="#d62728", ms=3,
                    label="estimate" if m == 0 else None)
            ax.plot(target[:end, m, 0], target[:end, m, 1], "-", color="k", lw=0.8)
            ax.plot(target[end - 1, m, 0], target[end - 1, m, 1], "*", color="k", ms=10, label="target" if m == 0 else None)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
        ax.grid(alpha=0.3)
        if c == 0:
            ax.legend(fontsize=8, loc="best")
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

    Left (``log``): log axis, band = interquartile range (25-75% of episodes). Right: linear axis
    from step 3 (the first LS estimate), band = IQM +- SD (the paper's presentation).
    ``errors[name]`` is ``[episodes, steps]`` metres; step t (1..T) is plotted at x = t.
    """
    panels = 2 if log else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.2 * panels, 4.2), squeeze=False)
    top = 0.0
    for i, (name, err) in enumerate(errors.items()):
        st = metrics.per_step_stats(err)
        x = np.arange(1, err.shape[1] + 1)
        colour = _colour(name, i)
        ls = "--" if name == "predefined" else "-"
        if log:
            ax = axes[0, 0]
            ax.plot(x, st["iqm"], color=colour, lw=1.4, label=name, ls=ls)
            ax.fill_between(x, st["q25"], st["q75"], color=colour, alpha=0.15, lw=0)
        ax = axes[0, panels - 1]
        ax.plot(x, st["iqm"], color=colour, lw=1.4, label=name, ls=ls)
        ax.fill_between(x, np.maximum(st["iqm"] - st["sd"], 0.0), st["iqm"] + st["sd"], color=colour, alpha=0.12, lw=0)
        if err.shape[1] >= 10:  # scale the linear panel to the settled part (after step 10)
            top = max(top, 1.1 * float(np.max((st["iqm"] + st["sd"])[9:])))
    horizon = max(e.shape[1] for e in errors.values())
    for ax in axes[0]:
        for edge in (75, 125):
            if edge < horizon:
                ax.axvline(edge + 0.5, color="grey", lw=0.6, ls=":")
        ax.set_xlabel("step (after the t-th action)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    if log:
        axes[0, 0].set_yscale("log")
        axes[0, 0].set_ylabel("estimate error (m): IQM, band 25-75%")
        axes[0, 1].set_ylabel("estimate error (m): IQM, band +- SD")
        axes[0, 1].set_xlim(3, horizon)
        axes[0, 1].set_ylim(0, min(top, 60.0) if top > 0 else None)
    else:
        axes[0, 0].set_ylabel("estimate error (m): IQM, band +- SD")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)

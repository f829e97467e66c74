"""The paper's figures (experiments/plots.py): what each one shows, read back from the matplotlib figure."""

import json

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from experiments import cli, metrics, plots


@pytest.fixture
def figures(monkeypatch):
    """Every figure a plots function saves, before it is closed."""
    saved = []
    original = plots.save

    def keep(fig, stem):
        saved.append(fig)
        return original(fig, stem)

    monkeypatch.setattr(plots, "save", keep)
    return saved


def _errors(rng, names=("saca", "predefined", "reference-orbit"), episodes=40, steps=200):
    # skewed per-step errors (lognormal), as the real ones are: +- SD bands would go below 0
    return {n: rng.lognormal(np.log(1.0 + i), 1.2, size=(episodes, steps)) for i, n in enumerate(names)}


def test_error_per_step_bands_legend_and_window_labels(tmp_path, figures):
    errors = _errors(np.random.default_rng(0))
    files = plots.error_per_step(errors, tmp_path / "fig7")
    assert [p.rsplit(".", 1)[1] for p in files] == ["png", "svg"]
    (fig,) = figures
    axes = fig.axes
    assert len(axes) == 2 and axes[0].get_yscale() == "log" and axes[1].get_yscale() == "linear"
    for ax in axes:
        # every policy, reference-orbit included, is in the legend of both panels
        assert [t.get_text() for t in ax.get_legend().get_texts()] == list(errors)
        # the bands are the interquartile range of the episodes, not IQM +- SD clipped at 0
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == len(errors)
        for band, err in zip(bands, errors.values()):
            st = metrics.per_step_stats(err)
            y = band.get_paths()[0].vertices[:, 1]
            np.testing.assert_allclose([y.min(), y.max()], [st["q25"].min(), st["q75"].max()], rtol=1e-9)
            assert y.min() > 0
        # the window edges are drawn and labelled
        edges = sorted(line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == ":")
        assert edges == [75.5, 125.5]
        labels = [t.get_text() for t in ax.texts]
        assert "steps 1-75" in labels and "steps 126-200" in labels
    assert "25-75%" in axes[1].get_ylabel()


def test_error_per_step_short_and_linear(tmp_path, figures):
    errors = _errors(np.random.default_rng(1), names=("a", "b"), steps=60)
    plots.error_per_step(errors, tmp_path / "short", log=False)
    (fig,) = figures
    (ax,) = fig.axes
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["a", "b"]
    assert not ax.texts  # 60 steps: no window edge inside the plot
    assert ax.get_ylim()[0] == 0


def _trajectory(centre, radius, steps=40):
    angle = np.linspace(0, 2 * np.pi, steps + 1)
    tracker = np.stack([centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle)], axis=-1)
    target = np.broadcast_to(np.asarray(centre, float), tracker.shape)
    return {
        "tracker": tracker[None, :, None, :],
        "estimate": target[None, :, None, :] + 0.001,
        "target": target[None, :, None, :].copy(),
        "has_estimate": np.ones((1, steps + 1, 1), dtype=bool),
    }


def test_trajectories_share_axes(tmp_path, figures):
    panels = {"15 m": _trajectory((0.2, 0.1), 0.05), "200 m": _trajectory((0.2, 0.1), 0.3)}
    plots.trajectories(panels, tmp_path / "own")
    plots.trajectories(panels, tmp_path / "shared", share_axes=True)
    own, shared = figures
    # own scales: the small loop's panel is zoomed in
    assert own.axes[0].get_xlim()[1] - own.axes[0].get_xlim()[0] < 0.5 * (own.axes[1].get_xlim()[1] - own.axes[1].get_xlim()[0])
    a, b = shared.axes
    assert a.get_xlim() == b.get_xlim() and a.get_ylim() == b.get_ylim()
    x0, x1 = a.get_xlim()
    assert x0 < 0.2 - 0.3 and x1 > 0.2 + 0.3  # holds the big loop
    assert np.isclose(x1 - x0, a.get_ylim()[1] - a.get_ylim()[0])  # square, so the loops stay round
    assert "start" in [t.get_text() for t in a.get_legend().get_texts()]


def test_training_curves_label_each_runs_window(tmp_path, figures):
    data = {
        "episode": np.array([100.0, 200.0, 300.0]), "reward_mean": np.array([1.0, 2.0, 3.0]),
        "reward_std": np.ones(3), "error_m": np.array([50.0, 20.0, 10.0]),
    }
    plots.training_curves({"a": data, "b": data}, tmp_path / "same", 1000, 500)
    plots.training_curves({"a": data, "b": data}, tmp_path / "mixed", {"a": 200, "b": 1000}, {"a": 100, "b": 500})
    same, mixed = figures
    assert same.axes[0].get_ylabel() == "episode reward (rolling 1000)"
    assert same.axes[1].get_ylabel() == "estimate error, m (rolling 500)"
    assert mixed.axes[0].get_ylabel() == "episode reward (rolling: a 200, b 1000)"
    assert mixed.axes[1].get_ylabel() == "estimate error, m (rolling: a 100, b 500)"


def _fake_run(folder, config_name):
    from pathlib import Path

    folder.mkdir()
    configs = Path(__file__).resolve().parents[2] / "experiments" / "configs"
    (folder / "config.toml").write_text((configs / f"{config_name}.toml").read_text())
    rows = [
        {"episodes": e, "rollout/episode_reward_mean": -e / 100, "rollout/episode_reward_std": 1.0, "rollout/estimate_error_m_mean": 100.0 / e}
        for e in (100, 200, 300)
    ]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_plot_training_labels_the_real_windows(tmp_path, figures, capsys):
    """`plot training` of a quick run (window 200) and a fast run (window 1000) labels both windows,
    not the first run's for all."""
    _fake_run(tmp_path / "quick", "quick")
    _fake_run(tmp_path / "fast", "fast")
    assert cli.main(["plot", "training", str(tmp_path / "quick"), str(tmp_path / "fast"), "--out", str(tmp_path / "curves")]) == 0
    assert cli.main(["plot", "training", str(tmp_path / "fast"), "--out", str(tmp_path / "fast_only")]) == 0
    mixed, fast = figures
    assert mixed.axes[0].get_ylabel() == "episode reward (rolling: quick 200, fast 1000)"
    assert fast.axes[0].get_ylabel() == "episode reward (rolling 1000)"
    assert fast.axes[1].get_ylabel() == "estimate error, m (rolling 500)"
    assert (tmp_path / "curves.png").is_file()


def test_plot_trajectories_share_axes_and_names(tmp_path, figures):
    out = str(tmp_path / "fig4")
    assert cli.main(["plot", "trajectories", "predefined", "orbit=reference-orbit", "--steps", "30", "--out", out]) == 0
    assert cli.main(["plot", "trajectories", "predefined", "orbit=reference-orbit", "--steps", "30", "--share-axes", "--out", out]) == 0
    own, shared = figures
    assert [ax.get_title().split(":")[0] for ax in shared.axes] == ["predefined", "orbit"]
    a, b = shared.axes
    assert a.get_xlim() == b.get_xlim() and a.get_ylim() == b.get_ylim()

"""Checkpoints that verify themselves and record their env (issue 12, items 1, 2 and 4):
digest, damaged files, fallback on resume, the env a loaded learner rebuilds, elapsed time."""

import hashlib
import json
import shutil
import time

import numpy as np
import pytest
from checkpoint_helpers import TINY_LEARNER
import torch

import algorithms
from algorithms import SAC, CorruptCheckpointError, SACConfig, TargetMatchVectorEnv
from algorithms import checkpoint as ckpt
from algorithms.state import CHECKPOINT_FORMAT
from experiments import cli, learners, training
from experiments.config import load_config
from experiments.errors import UserError
from experiments.policies import SHIPPED_DIR, LearnedPolicy, resolve_policy
from rostrack_mpe.residual import ResidualVectorEnv

SMALL = {**TINY_LEARNER, "checkpoint_every_episodes": 40, "keep_checkpoints": 2}
# a run of the tracking env small enough for seconds: depth 200 m, residual actions on the predefined path
TINY_RUN = [
    "run.episodes=16", "algo.log_every_episodes=8", "algo.checkpoint_every_episodes=8", "algo.num_envs=4", "env.max_cycles=20",
    "env.depth_m=200", "run.residual_base=predefined", "run.residual_scale=0.5", "algo.random_episodes=8",
    "algo.buffer_size=2000", "algo.batch_size=32", "algo.updates_per_round=2",
]  # fmt: skip


class Interrupt(Exception):
    pass


def _env():
    return TargetMatchVectorEnv(8, 1)


def _flip(path, position):
    """Flip the lowest bit of the byte at ``position`` (negative: from the end)."""
    data = bytearray(path.read_bytes())
    data[position] ^= 0x01
    path.write_bytes(bytes(data))


def _payload_start(path):
    return path.read_bytes().index(b"\n") + 1


def _one_line(exc, *fragments):
    message = str(exc)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, message


def _assert_same_weights(a, b):
    for name, net in a._networks().items():
        assert torch.equal(net.flat.data, b._networks()[name].flat.data), name


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("saved") / "model.pt"
    SAC(SACConfig(**SMALL), _env()).learn(40).save(path)
    return path


# --------------------------------------------------------------------------- the file format
def test_a_checkpoint_starts_with_a_header_naming_format_and_digest(saved):
    data = saved.read_bytes()
    header, payload = data[: data.index(b"\n")].decode(), data[data.index(b"\n") + 1 :]
    assert header == f"ROSTRACK-CHECKPOINT 2 sha256={hashlib.sha256(payload).hexdigest()} bytes={len(payload)}"
    assert ckpt.FILE_FORMAT == CHECKPOINT_FORMAT == 2 and ckpt.load(saved)["format"] == 2


@pytest.mark.parametrize("where", ["payload start", "payload middle", "payload end", "digest", "size", "magic", "newline"])
def test_a_flipped_bit_anywhere_is_a_one_line_error_naming_the_file(tmp_path, saved, where):
    path = tmp_path / "flipped.pt"
    shutil.copy(saved, path)
    start = _payload_start(path)
    header = path.read_bytes()[:start]
    position = {
        "payload start": start,
        "payload middle": (start + path.stat().st_size) // 2,
        "payload end": -1,
        "digest": header.index(b"sha256=") + 10,
        "size": header.index(b"bytes=") + 6,
        "magic": 3,
        "newline": start - 1,
    }[where]
    _flip(path, position)
    for load in (ckpt.load, SAC.load, algorithms.load_learner, algorithms.read_checkpoint):
        with pytest.raises(CorruptCheckpointError) as info:
            load(path)
        _one_line(info.value, f"checkpoint {path} is corrupt")
        assert info.value.path == path


def test_every_sampled_payload_bit_flip_is_caught(tmp_path, saved):
    """40 flips spread over the payload: none loads (format 1 loaded 61 of 100 with changed weights)."""
    size, start = saved.stat().st_size, _payload_start(saved)
    for position in np.linspace(start, size - 1, 40).astype(int):
        path = tmp_path / f"flip{position}.pt"
        shutil.copy(saved, path)
        _flip(path, int(position))
        with pytest.raises(CorruptCheckpointError, match="SHA-256 digest does not match"):
            SAC.load(path)


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"", "the file is empty"),
        (b"this is not a torch file", "not a rostrack checkpoint"),
        ("truncated", "truncated or damaged"),
        ("truncated format 1", "a format-1 file (no header) that is not a complete torch file"),
        ("extra line", "header line is damaged"),
    ],
)
def test_empty_text_and_truncated_files_are_one_line_errors(tmp_path, saved, content, reason):
    path = tmp_path / "bad.pt"
    data = saved.read_bytes()
    if content == "truncated":
        content = data[:1000]
    elif content == "truncated format 1":
        content = data[_payload_start(saved) :][:1000]
    elif content == "extra line":
        content = data.replace(b" bytes=", b"\nbytes=", 1)
    path.write_bytes(content)
    with pytest.raises(CorruptCheckpointError) as info:
        SAC.load(path)
    _one_line(info.value, str(path), reason)


def test_non_finite_weights_with_a_valid_digest_are_named(tmp_path):
    learner = SAC(SACConfig(**SMALL), _env()).learn(40)
    state = learner._state_dict()
    state["networks"]["actor"][0] = float("nan")
    path = ckpt.atomic_save(state, tmp_path / "nan.pt")
    with pytest.raises(CorruptCheckpointError) as info:
        SAC.load(path)
    _one_line(info.value, str(path), "non-finite weights in actor")


def test_a_state_without_learner_keys_is_corrupt_not_a_key_error(tmp_path):
    path = ckpt.atomic_save({"format": 2, "algorithm": "sac"}, tmp_path / "keys.pt")
    with pytest.raises(CorruptCheckpointError, match=r"holds no learner state \(missing config, spec"):
        SAC.load(path)


# --------------------------------------------------------------------------- resume
@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_resume_falls_back_to_the_previous_checkpoint_and_says_so(tmp_path, damage):
    config = SACConfig(**SMALL)
    reference = SAC(config, _env()).learn(240, log_dir=tmp_path / "ref")

    def kill(learner, row):
        if row["episodes"] >= 160:
            raise Interrupt

    with pytest.raises(Interrupt):
        SAC(config, _env()).learn(240, kill, log_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ckpt")
    older, newest = ckpt.list_checkpoints(tmp_path / "ckpt")
    if damage == "flip":
        _flip(newest, -7)
    else:
        newest.write_bytes(newest.read_bytes()[:500])
    messages = []
    resumed = SAC(config, _env()).learn(
        240, log_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ckpt", resume=True, on_message=messages.append
    )
    assert len(messages) == 1
    _one_line(messages[0], f"checkpoint {newest} is corrupt", f"resumed from {older.name}", f"{newest.name}.damaged")
    assert (tmp_path / "ckpt" / f"{newest.name}.damaged").is_file()
    _assert_same_weights(resumed, reference)
    assert resumed.num_gradient_steps == reference.num_gradient_steps

    def rows(directory):
        lines = (directory / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(line).items() if not k.endswith("_per_s") and k not in ("time/sps", "time/elapsed_s")} for line in lines]

    assert rows(tmp_path / "run") == rows(tmp_path / "ref")


def test_the_fallback_warns_without_a_message_callback(tmp_path):
    config = SACConfig(**SMALL)
    SAC(config, _env()).learn(120, checkpoint_dir=tmp_path)
    _flip(ckpt.latest_checkpoint(tmp_path), -3)
    with pytest.warns(UserWarning, match=r"is corrupt: .*resumed from checkpoint_\d+\.pt"):
        SAC(config, _env()).learn(160, checkpoint_dir=tmp_path, resume=True)


def test_resume_with_no_intact_checkpoint_is_refused_in_one_line(tmp_path):
    config = SACConfig(**SMALL)
    SAC(config, _env()).learn(120, checkpoint_dir=tmp_path)
    paths = ckpt.list_checkpoints(tmp_path)
    assert len(paths) == 2
    for path in paths:
        _flip(path, -3)
    with pytest.raises(ValueError) as info:
        SAC(config, _env()).learn(160, checkpoint_dir=tmp_path, resume=True)
    _one_line(info.value, f"cannot resume: no intact checkpoint in {tmp_path}", paths[0].name, paths[1].name)
    assert ckpt.list_checkpoints(tmp_path) == paths  # nothing renamed: the caller decides


def test_resume_with_another_env_is_refused_naming_the_field(tmp_path):
    config = SACConfig(**{**SMALL, "env_kwargs": {"gain": 0.8}})
    SAC(config).learn(80, checkpoint_dir=tmp_path)
    other = config.replace(env_kwargs={"gain": 0.5, "episode_length": 5})
    with pytest.raises(ValueError) as info:
        SAC(other).learn(160, checkpoint_dir=tmp_path, resume=True)
    _one_line(info.value, "cannot resume: the checkpoint's env differs in gain (0.8 -> 0.5), episode_length (None -> 5)")
    with pytest.raises(ValueError, match=r"env differs in env_id \('target-match' -> 'Pendulum-v1'\)"):
        SAC(config.replace(env_id="Pendulum-v1"), _env()).learn(160, checkpoint_dir=tmp_path, resume=True)


def test_elapsed_time_is_in_every_checkpoint_and_survives_a_resume(tmp_path):
    config = SACConfig(**SMALL)
    first = SAC(config, _env()).learn(80, checkpoint_dir=tmp_path)
    path = ckpt.latest_checkpoint(tmp_path)
    state = ckpt.load(path)
    assert 0 < state["counters"]["elapsed_s"] <= first.elapsed_s
    state["counters"]["elapsed_s"] = 1000.0  # as if the first session had trained for 1000 s
    ckpt.atomic_save(state, path)
    assert SAC.load(path).elapsed_s == 1000.0
    start = time.perf_counter()
    resumed = SAC(config, _env()).learn(160, checkpoint_dir=tmp_path, resume=True)
    session = time.perf_counter() - start
    assert 1000.0 < resumed.elapsed_s <= 1000.0 + session
    assert 1000.0 < ckpt.load(ckpt.latest_checkpoint(tmp_path))["counters"]["elapsed_s"] <= resumed.elapsed_s


# --------------------------------------------------------------------------- the env a checkpoint records
@pytest.fixture(scope="module")
def residual_run(tmp_path_factory):
    """A run trained through experiments.training at 200 m depth with residual actions."""
    out = tmp_path_factory.mktemp("runs")
    cfg = load_config("quick", [*TINY_RUN, f"run.out_dir={out}"])
    result = training.train_run(cfg, progress=None, final_eval=False)
    return cfg, out / "quick", result


def test_a_loaded_checkpoint_rebuilds_the_runs_env_and_acts_like_its_policy(residual_run):
    cfg, run_dir, _ = residual_run
    learner = SAC.load(run_dir / "checkpoints" / "final.pt")
    kwargs = learner.config.env_kwargs
    assert learner.config.env_id == "tracking" and kwargs["residual_base"] == "predefined" and kwargs["residual_scale"] == 0.5
    env = learner._require_env()
    assert isinstance(env, ResidualVectorEnv) and env.scale == 0.5
    assert env.config == cfg.env and env.config.depth_m == 200.0 and env.config.max_cycles == 20
    policy = LearnedPolicy.of_run(learners.load_learner(run_dir / "checkpoints" / "final.pt", cfg), cfg)
    assert policy.residual_base is None  # the learner composes; LearnedPolicy must not again
    obs, _ = env.reset(seed=5)
    for _ in range(6):
        action = learner.predict(obs)
        np.testing.assert_array_equal(action, policy(obs))
        obs = env.env.step(action)[0]  # the plain env, stepped with the composed action
    raw = learner._act(obs, "deterministic")
    np.testing.assert_array_equal(learner.predict(obs), np.clip(env.base(obs) + 0.5 * raw.astype(np.float64), -1, 1).astype(np.float32))


def test_the_recorded_env_round_trips_to_the_same_tracking_config(residual_run):
    from rostrack_mpe.config import TrackingConfig

    cfg, run_dir, _ = residual_run
    kwargs = dict(SAC.load(run_dir / "checkpoints" / "final.pt").config.env_kwargs)
    del kwargs["residual_base"], kwargs["residual_scale"]
    assert TrackingConfig(**kwargs) == cfg.env
    assert all(isinstance(v, (int, float, str, type(None))) for v in kwargs.values())


def test_provenance_wall_time_is_the_learners_elapsed_time(residual_run):
    _, run_dir, result = residual_run
    learner = SAC.load(run_dir / "checkpoints" / "final.pt")
    assert result["provenance"]["wall_s"] == round(learner.elapsed_s, 1) > 0


def test_rostrack_train_resume_reports_the_fallback_and_ends_where_the_run_did(tmp_path, residual_run, monkeypatch):
    _, run_dir, _ = residual_run
    copy = tmp_path / "runs" / "quick"
    shutil.copytree(run_dir, copy)
    (copy / "config.toml").unlink()  # it names the fixture's out_dir
    older, newest = ckpt.list_checkpoints(copy / "checkpoints")
    _flip(newest, -5)
    monkeypatch.chdir(tmp_path)
    messages = []
    result = training.train_run(load_config("quick", TINY_RUN), resume=True, progress=messages.append, final_eval=False)
    fallback = [m for m in messages if "is corrupt" in m]
    assert len(fallback) == 1 and f"resumed from {older.name}" in fallback[0], messages
    assert result["provenance"]["episodes"] == 16
    _assert_same_weights(SAC.load(result["checkpoint"]), SAC.load(run_dir / "checkpoints" / "final.pt"))


def test_the_budget_on_resume_subtracts_the_checkpoints_elapsed_time(tmp_path, residual_run, monkeypatch):
    _, run_dir, _ = residual_run
    copy = tmp_path / "runs" / "quick"
    shutil.copytree(run_dir, copy)
    (copy / "config.toml").unlink()  # [run] episodes and max_minutes change; the env does not
    latest = ckpt.latest_checkpoint(copy / "checkpoints")
    state = ckpt.load(latest)
    state["counters"]["elapsed_s"] = 3600.0
    ckpt.atomic_save(state, latest)
    monkeypatch.chdir(tmp_path)
    cfg = load_config("quick", [*TINY_RUN, "run.episodes=400", "run.max_minutes=60"])
    provenance = training.train_run(cfg, resume=True, progress=None, final_eval=False)["provenance"]
    assert provenance["stopped_by"] == "wall-time budget" and provenance["episodes"] < 400
    assert provenance["episodes"] == 16  # the budget is checked before every env step: spent, so none
    assert 3600.0 <= provenance["wall_s"] < 3660.0


def test_resume_without_config_toml_is_refused_when_the_env_differs(tmp_path, residual_run, capsys, monkeypatch):
    cfg, run_dir, _ = residual_run
    copy = tmp_path / "runs" / "quick"
    shutil.copytree(run_dir, copy)
    (copy / "config.toml").unlink()
    monkeypatch.chdir(tmp_path)
    sets = [a for s in TINY_RUN if s != "env.depth_m=200" for a in ("--set", s)]
    capsys.readouterr()
    assert cli.main(["train", "quick", *sets, "--set", "env.depth_m=15", "--set", "env.preset=test1", "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "cannot resume: the checkpoint's env differs in depth_m (200.0 -> 15.0), error_threshold_m (0.3 -> 0.0)" in err
    assert not (copy / "config.toml").exists()  # refused before anything was written
    with pytest.raises(UserError, match=r"env differs in residual_scale \(0.5 -> 1.0\)"):
        training.train_run(load_config("quick", [s for s in TINY_RUN if s != "run.residual_scale=0.5"]), resume=True, progress=None)


def test_a_run_config_that_disagrees_with_its_checkpoint_is_refused_on_load(residual_run):
    cfg, run_dir, _ = residual_run
    other = cfg.replace_sections(env={"depth_m": 15.0})
    with pytest.raises(UserError, match=r"records another env than the one given: it differs in depth_m \(200.0 -> 15.0\)"):
        learners.load_learner(run_dir / "checkpoints" / "final.pt", other)


def test_evaluate_of_a_damaged_file_is_one_line_with_a_nonzero_exit(tmp_path, residual_run, capsys):
    shutil.copytree(residual_run[1], tmp_path / "quick")
    final = tmp_path / "quick" / "checkpoints" / "final.pt"
    _flip(final, -100)
    capsys.readouterr()
    assert cli.main(["evaluate", str(final), "--episodes", "2", "--steps", "5", "--bootstrap-reps", "20"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"checkpoint {final} is corrupt: its SHA-256 digest does not match" in err


# --------------------------------------------------------------------------- format 1
def _format1(learner, path):
    """What rostrack wrote before the digest: a bare torch.save, format 1, no env, no elapsed_s."""
    state = learner._state_dict()
    state["format"] = 1
    state["config"]["env_kwargs"] = {}
    del state["counters"]["elapsed_s"]
    torch.save(state, path)
    return path


def test_a_format_1_file_loads_for_predict_and_gets_its_env_from_the_caller(tmp_path):
    learner = SAC(SACConfig(**SMALL), _env()).learn(40)
    path = _format1(learner, tmp_path / "old.pt")
    old = SAC.load(path)
    obs = np.random.default_rng(0).normal(size=(4, 1, 2)).astype(np.float32)
    np.testing.assert_array_equal(old.predict(obs), learner.predict(obs))
    assert old.elapsed_s == 0.0
    with pytest.raises(ValueError, match="format-1 checkpoint, which does not record its env; pass env= or env_kwargs="):
        old.learn(80)
    with pytest.raises(ValueError, match="format-1 checkpoint"):
        old.save(tmp_path / "again.pt")
    given = SAC.load(path, env_kwargs={"gain": 0.5})
    assert given.config.env_kwargs == {"gain": 0.5} and given._require_env().gain == 0.5
    shutil.copy(path, tmp_path / "checkpoint_000000000040.pt")
    with pytest.raises(ValueError, match="cannot resume from .*a format-1 checkpoint does not record its env"):
        SAC(SACConfig(**SMALL), _env()).learn(80, checkpoint_dir=tmp_path, resume=True)


@pytest.mark.parametrize("name", ["saca-depth200", "saca-test2b-15m", "saca-test2b-15m-fast", "sacc-test2b-15m"])
def test_shipped_format_1_checkpoints_take_their_env_from_config_toml(name):
    final = SHIPPED_DIR / name / "checkpoints" / "final.pt"
    assert not final.read_bytes().startswith(ckpt.MAGIC)  # still the old files
    spec = resolve_policy(name)
    learner = learners.load_learner(final, spec.train_config)
    assert learner.config.env_kwargs == learners.env_kwargs(spec.train_config)
    assert learner._require_env().config == spec.train_config.env
    policy = spec.make(spec.train_config.env)
    obs = np.zeros((2, 1, spec.train_config.env.obs_dim), np.float32)
    np.testing.assert_array_equal(policy(obs), SAC.load(final).predict(obs))

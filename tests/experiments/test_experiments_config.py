"""Run configs: shipped files load, mistakes are one-line errors naming file, key and allowed values."""

import json
from pathlib import Path

import pytest

from experiments import config as cfgmod
from experiments.config import ConfigError, load_config, loads_config, parse_override

SHIPPED = sorted(cfgmod.CONFIG_DIR.glob("*.toml"))
PAPER_SET = [
    f"{t}_{a}" for t in ("test1", "test2a", "test2b") for a in ("ddpg", "td3", "sacc", "saca")
] + ["depth15_saca", "depth200_saca", "quick"]


def test_env_id_matches_the_env():
    import rostrack_mpe

    assert cfgmod.ENV_ID == rostrack_mpe.ENV_ID


def test_every_paper_experiment_has_a_config():
    names = {p.stem for p in SHIPPED}
    assert set(PAPER_SET) <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_configs_load_and_validate(path):
    cfg = load_config(path)
    assert cfg.run.name
    from experiments import learners

    lcfg = learners.learner_config(cfg)  # the [algo] table is valid for the learner
    assert lcfg.seed == cfg.seed == cfg.algo["seed"]  # every shipped config names its seed
    # the resolved config round-trips through TOML
    again = loads_config(cfg.to_toml(), source="resolved.toml")
    assert again.to_dict() == cfg.to_dict()


def test_paper_settings():
    t1, t2a, t2b = (load_config(f"{t}_saca") for t in ("test1", "test2a", "test2b"))
    assert (t1.env.error_threshold_m, t2a.env.error_threshold_m, t2b.env.error_threshold_m) == (0.0, 1.0, 0.3)
    assert load_config("depth200_saca").env.depth_m == 200.0
    assert load_config("test2b_saca").algo["autotune_alpha"] is True
    assert load_config("test2b_sacc").algo["autotune_alpha"] is False
    assert load_config("test2b_sacc").algo["alpha"] == 0.005
    assert load_config("test2b_td3").run.algorithm == "td3"


@pytest.mark.parametrize("test", ["test1", "test2a", "test2b"])
@pytest.mark.parametrize("learner", ["ddpg", "td3", "sacc", "saca"])
def test_the_twelve_paper_configs_differ_only_by_test_and_learner(test, learner):
    """Each test*_* config extends its test's DDPG config, which extends test2b_ddpg: its own name,
    the test's reward preset and the learner's settings, everything else shared (section V-B)."""
    cfg = load_config(f"{test}_{learner}")
    base = load_config("test2b_ddpg").to_dict()
    assert cfg.run.name == f"{test}_{learner}"
    assert cfg.env.error_threshold_m == {"test1": 0.0, "test2a": 1.0, "test2b": 0.3}[test]
    assert cfg.run.algorithm == {"ddpg": "ddpg", "td3": "td3", "sacc": "sac", "saca": "sac"}[learner]
    if learner.startswith("sac"):
        assert (cfg.algo["alpha"], cfg.algo["autotune_alpha"]) == ((0.005, False) if learner == "sacc" else (0.05, True))
    mine = cfg.to_dict()
    assert mine["eval"] == base["eval"] and mine["run"]["episodes"] == base["run"]["episodes"]
    shared = ("seed", "num_envs", "log_every_episodes", "checkpoint_every_episodes", "reward_window", "error_window")
    assert {k: mine["algo"][k] for k in shared} == {k: base["algo"][k] for k in shared}


def test_the_twelve_paper_configs_are_the_sweep_grid_of_test2b_ddpg():
    """`sweep test2b_ddpg --grid algo.preset=... --grid env.preset=...` trains the same twelve
    learner configs as the files (all but the run's name and description)."""
    for test in ("test1", "test2a", "test2b"):
        for learner in ("ddpg", "td3", "sacc", "saca"):
            mine = load_config(f"{test}_{learner}").to_dict()
            grid = load_config("test2b_ddpg", [f"algo.preset={learner}", f"env.preset={test}"]).to_dict()
            for d in (mine, grid):
                del d["run"]["name"], d["run"]["description"]
            assert mine == grid


def test_an_algo_preset_sets_the_algorithm_and_its_values(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[algo]\npreset = "saca"\nalpha = 0.2\nbatch_size = 64\n')
    cfg = load_config(path)
    assert (cfg.run.algorithm, cfg.algo_preset) == ("sac", "saca")
    assert cfg.algo == {"alpha": 0.2, "autotune_alpha": True, "batch_size": 64}  # a key beside it wins
    again = loads_config(cfg.to_toml(), source="again.toml")
    assert again.to_dict() == cfg.to_dict()  # a run's written config.toml reads back the same


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["algo.preset=sac"], "preset = 'sac' is invalid; allowed: one of 'ddpg', 'td3', 'sacc', 'saca'"),
        (["run.algorithm=ddpg"], "[run] algorithm = 'ddpg' contradicts [algo] preset = 'sacc' (a sac preset); allowed: 'sac', or no [run] algorithm"),
    ],
)
def test_a_bad_or_contradicted_preset_is_refused(sets, message):
    with pytest.raises(ConfigError, match="^--set " + sets[0].replace(".", r"\.") + ": ") as info:
        load_config("test2b_sacc", sets)
    assert message in str(info.value)


def test_a_resolved_config_refuses_another_preset():
    with pytest.raises(ConfigError, match="its preset cannot change"):
        load_config("test2b_sacc").with_overrides(["algo.preset=td3"])


def test_extends_merges_key_by_key_and_names_the_run_after_the_child(tmp_path):
    (tmp_path / "parent.toml").write_text(
        'env_id = "rostrack/tracking-v0"\n[run]\nname = "parent"\nepisodes = 7\n[env]\npreset = "test1"\n'
    )
    (tmp_path / "middle.toml").write_text('extends = "parent"\n[algo]\nnum_envs = 3\n')
    (tmp_path / "child.toml").write_text('extends = "middle.toml"\n[env]\ndepth_m = 200.0\n')
    cfg = load_config(tmp_path / "child.toml")
    assert cfg.run.name == "child"  # never the parent's name: its run folder would collide
    assert (cfg.run.episodes, cfg.algo["num_envs"]) == (7, 3)
    assert (cfg.env.error_threshold_m, cfg.env.depth_m) == (0.0, 200.0)
    assert "extends" not in cfg.to_toml()  # a run's written config is whole


def test_extends_errors_name_the_file(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="a.toml: extends itself through"):
        load_config(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('extends = "nowhere"\n')
    with pytest.raises(ConfigError, match="c.toml: extends = 'nowhere': config 'nowhere' not found"):
        load_config(tmp_path / "c.toml")
    (tmp_path / "d.toml").write_text("extends = 3\n")
    with pytest.raises(ConfigError, match="d.toml: extends = 3 is invalid"):
        load_config(tmp_path / "d.toml")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def test_typo_in_a_key_is_an_error(tmp_path):
    path = _write(tmp_path, '[run]\nepisdoes = 10\n')
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert str(path) in msg and "episdoes" in msg and "did you mean 'episodes'" in msg and "allowed:" in msg
    assert "\n" not in msg


def test_typo_in_env_and_algo_keys(tmp_path):
    with pytest.raises(ConfigError, match=r"\[env\] unknown key 'dept_m'.*depth_m"):
        load_config(_write(tmp_path, "[env]\ndept_m = 15\n"))
    from experiments import learners

    cfg = load_config(_write(tmp_path, "[algo]\nalfa = 0.1\n"))
    with pytest.raises(ConfigError, match=r"bad.toml: \[algo\] unknown key 'alfa'.*did you mean 'alpha'.*allowed:"):
        learners.learner_config(cfg)
    cfg = load_config(_write(tmp_path, "[algo]\nseeed = 3\n"))
    with pytest.raises(ConfigError, match=r"\[algo\] unknown key 'seeed'.*did you mean 'seed'"):
        learners.learner_config(cfg)
    with pytest.raises(ConfigError, match=r"\[run\] unknown key 'seeed' \(did you mean \[algo\] 'seed'\?\)"):
        load_config(_write(tmp_path, "[run]\nseeed = 3\n"))


def test_unknown_section(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown top-level key 'trainig'.*allowed: run, env, algo, eval, env_id"):
        load_config(_write(tmp_path, "[trainig]\nx = 1\n"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[run]\nepisodes = "ten"\n', r"\[run\] episodes = 'ten' is invalid; allowed: an integer in \[1, 1000000000\]"),
        ('[run]\nalgorithm = "ppo"\n', r"\[run\] algorithm = 'ppo' is invalid; allowed: one of 'ddpg', 'td3', 'sac'"),
        ("[env]\ndepth_m = -5\n", r"\[env\] depth_m=-5.0 is invalid; allowed: a number in"),
        ('[env]\nrange_noise = "laplace"\n', r"\[env\] range_noise='laplace' is invalid"),
        ("[eval]\nconfidence = 2.0\n", r"\[eval\] confidence = 2.0 is invalid"),
        ('[env]\npreset = "test3"\n', r"\[env\] preset = 'test3' is invalid; allowed: one of 'test1', 'test2a', 'test2b'"),
        ("[run\nname = 1\n", "invalid TOML"),
    ],
)
def test_wrong_types_and_ranges(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_config(_write(tmp_path, text))


def test_other_env_version(tmp_path):
    path = _write(tmp_path, 'env_id = "rostrack/tracking-v1"\n[run]\nname = "x"\n')
    with pytest.raises(ConfigError, match=r"bad.toml: env_id = 'rostrack/tracking-v1' is a config for another env version; this rostrack provides 'rostrack/tracking-v0'"):
        load_config(path)


def test_missing_config():
    with pytest.raises(ConfigError, match="not found; pass a TOML file or one of the shipped configs: .*quick"):
        load_config("no_such_config")


def test_overrides():
    assert parse_override("run.episodes=50") == (["run", "episodes"], 50)
    assert parse_override("env.ls_window=300") == (["env", "ls_window"], 300)
    assert parse_override("run.name=foo") == (["run", "name"], "foo")  # not TOML: a string
    assert parse_override('run.name="foo bar"') == (["run", "name"], "foo bar")
    assert parse_override("algo.actor_hidden_sizes=[128, 64]") == (["algo", "actor_hidden_sizes"], [128, 64])
    cfg = load_config("quick", ["run.episodes=7", "env.depth_m=200", "env.ls_window=none", "eval.episodes=3"])
    assert cfg.run.episodes == 7 and cfg.env.depth_m == 200.0 and cfg.env.ls_window is None and cfg.eval.episodes == 3
    with pytest.raises(ConfigError, match="unknown section 'rn'.*did you mean 'run'"):
        load_config("quick", ["rn.episodes=3"])
    with pytest.raises(ConfigError, match="a key needs its section"):
        load_config("quick", ["episodes=3"])
    with pytest.raises(ConfigError, match="expected section.key=value"):
        load_config("quick", ["run.episodes"])
    with pytest.raises(ConfigError, match=r"\[run\] episodes = 0 is invalid"):
        load_config("quick", ["run.episodes=0"])


def test_run_name_is_checked(tmp_path):
    with pytest.raises(ConfigError, match="name = '../x' is invalid"):
        load_config("quick", ["run.name=../x"])


def test_name_defaults_to_file_stem(tmp_path):
    path = tmp_path / "my_run.toml"
    path.write_text("[run]\nepisodes = 3\n")
    assert load_config(path).run.name == "my_run"


def test_dump_toml_values():
    text = cfgmod.dump_toml({"a": 1, "t": {"x": 1.5, "s": 'q"uote', "l": [1, 2], "b": True, "n": None, "d": {"k": 2}}})
    import tomllib

    data = tomllib.loads(text)
    assert data == {"a": 1, "t": {"x": 1.5, "s": 'q"uote', "l": [1, 2], "b": True, "n": "none", "d": {"k": 2}}}


@pytest.mark.parametrize(
    "item, allowed",
    [
        ("run.max_minutes=ten", "allowed: a number in [0, 10000000]"),
        ("eval.confidence=high", "allowed: a number in [0.5, 0.999]"),
        ("run.residual_scale=half", "allowed: a number in (0, 1]"),
        ("run.episodes=1e400", "allowed: an integer"),
        ("env.depth_m=\"x\"", "allowed: a number in [0.0, 11000.0]"),
        ("env.depht_m=3", "did you mean 'depth_m'?"),
    ],
)
def test_a_bad_set_value_is_blamed_on_the_set_item(item, allowed):
    with pytest.raises(ConfigError) as raised:
        load_config("quick", [item])
    message = str(raised.value)
    assert message.startswith(f"--set {item}: ") and allowed in message, message


@pytest.mark.parametrize("text", ["first\rsecond", "tab\there", "bell\x07 and nul-free \x1b[31m", 'quote " back \\ slash'])
def test_any_string_round_trips_through_the_written_toml(tmp_path, text):
    cfg = load_config("quick", [f"run.description={json.dumps(text)}"])
    assert cfg.run.description == text
    path = tmp_path / "config.toml"
    path.write_text(cfg.to_toml(header=f"command: rostrack train quick --set run.description={text}"), encoding="utf-8")
    assert load_config(path).to_dict() == cfg.to_dict()


def test_a_control_character_in_the_run_name_is_refused():
    with pytest.raises(ConfigError, match=r"\[run\] name = 'a\\rb' is invalid"):
        load_config("quick", ['run.name="a\\rb"'])


# --------------------------------------------------------------------------- [run] and [algo]
LEGACY = (
    'env_id = "rostrack/tracking-v0"\n[run]\nname = "q"\nseed = 1\nepisodes = 400\nnum_envs = 4\nlog_every = 50\n'
    'checkpoint_every = 0\nreward_window = 200\nerror_window = 100\ndevice = "cpu"\ntorch_threads = 0\n'
    '[env]\npreset = "test2b"\n[algo]\nalpha = 0.05\n'
)
NEW_LAYOUT = (
    'env_id = "rostrack/tracking-v0"\n[run]\nname = "q"\nepisodes = 400\n[env]\npreset = "test2b"\n[algo]\nalpha = 0.05\n'
    'seed = 1\nnum_envs = 4\nlog_every_episodes = 50\ncheckpoint_every_episodes = 400\nreward_window = 200\n'
    'error_window = 100\ndevice = "cpu"\ntorch_threads = "none"\n'
)


def _learner_dict(cfg):
    import dataclasses

    from experiments.learners import learner_config

    return dataclasses.asdict(learner_config(cfg))


def test_the_learner_settings_are_algo_keys_with_the_learners_defaults():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new layout loads without a deprecation
        cfg = loads_config(NEW_LAYOUT, source="new.toml")
        default = loads_config("[run]\nepisodes = 5\n", source="bare.toml")
    assert not {"seed", "num_envs", "log_every", "checkpoint_every"} & set(cfg.to_dict()["run"])
    assert (cfg.seed, _learner_dict(cfg)["torch_threads"], _learner_dict(cfg)["checkpoint_every_episodes"]) == (1, None, 400)
    from algorithms.base import OffPolicyConfig

    learner_default = OffPolicyConfig()
    assert (default.seed, _learner_dict(default)["log_every_episodes"]) == (learner_default.seed, learner_default.log_every_episodes)
    again = loads_config(cfg.to_toml(), source="again.toml")
    assert again.to_dict() == cfg.to_dict() and _learner_dict(again) == _learner_dict(cfg)


def test_an_old_layout_loads_to_the_same_learner_config_with_a_deprecation_warning():
    with pytest.warns(DeprecationWarning, match=r"old\.toml: .*\[run\] checkpoint_every is deprecated; write \[algo\] checkpoint_every_episodes = 400"):
        old = loads_config(LEGACY, source="old.toml")
    assert _learner_dict(old) == _learner_dict(loads_config(NEW_LAYOUT, source="new.toml"))
    assert _learner_dict(loads_config(old.to_toml(), source="again.toml")) == _learner_dict(old)  # written in the new layout


@pytest.mark.parametrize("folder", sorted(p.parent for p in Path(cfgmod.CONFIG_DIR.parent, "checkpoints").glob("*/config.toml")), ids=lambda p: p.name)
def test_shipped_policies_records_load_through_the_legacy_keys(folder):
    with pytest.warns(DeprecationWarning, match=r"\[run\] seed is deprecated; write \[algo\] seed"):
        cfg = load_config(folder / "config.toml")
    assert cfg.seed == json.loads((folder / "provenance.json").read_text())["seed"]


def test_a_learner_setting_in_both_places_is_refused():
    with pytest.raises(ConfigError, match=r"^both\.toml: \[run\] log_every and \[algo\] log_every_episodes are the same learner setting"):
        loads_config("[run]\nlog_every = 5\n[algo]\nlog_every_episodes = 5\n", source="both.toml")


def test_the_later_source_of_a_learner_setting_wins_in_either_spelling(tmp_path):
    (tmp_path / "new_parent.toml").write_text("[algo]\nseed = 5\n")
    (tmp_path / "old_child.toml").write_text('extends = "new_parent"\n[run]\nseed = 7\n')
    (tmp_path / "old_parent.toml").write_text("[run]\nseed = 5\n")
    (tmp_path / "new_child.toml").write_text('extends = "old_parent"\n[algo]\nseed = 7\n')
    with pytest.warns(DeprecationWarning, match=r"old_child\.toml: \[run\] seed is deprecated"):
        assert load_config(tmp_path / "old_child.toml").seed == 7
    assert load_config(tmp_path / "new_child.toml").seed == 7
    assert load_config("quick", ["algo.seed=3"]).seed == 3
    with pytest.warns(DeprecationWarning, match=r"\[run\] seed is deprecated; write \[algo\] seed = 3"):
        assert load_config("quick", ["run.seed=3"]).seed == 3
    with pytest.warns(DeprecationWarning):
        assert load_config("quick").with_overrides(["run.seed=4"]).seed == 4


def test_sweep_sets_the_algo_seed():
    from experiments import sweep

    runs = sweep.plan("quick", [3, 4], [], [])
    assert [r["sets"][-2:] for r in runs] == [["algo.seed=3", "run.name=quick-s3"], ["algo.seed=4", "run.name=quick-s4"]]
    assert [load_config("quick", r["sets"]).seed for r in runs] == [3, 4]

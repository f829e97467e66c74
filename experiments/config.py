"""TOML run configs: one file per experiment, validated strictly on load.

A config has four sections and one top-level key::

    env_id = "rostrack/tracking-v0"   # the env version the config was written for (checked)

    [run]    # what `rostrack train` does: name, algorithm, episodes budget, evaluation cadence, folder
    [env]    # TrackingConfig fields (plus `preset = "test1" | "test2a" | "test2b"`)
    [algo]   # learner config fields, its defaults and its validation (experiments/learners.py):
             # seed, num_envs, device, torch_threads, logging and checkpoint cadence included;
             # or a preset = "ddpg" | "td3" | "sacc" | "saca" (the paper's four; it sets the
             # algorithm, and keys beside it replace its values)
    [eval]   # the evaluation protocol of section V-D (episodes, steps, seed, bootstrap)

Every mistake is a ``ConfigError`` whose one-line message names the file, the key and what is
allowed: an unknown section or key (a typo is an error, never ignored), a wrong type, a value out
of range, an ``env_id`` of another env version. ``--set section.key=value`` overrides parse the
value with TOML syntax (``--set run.episodes=50``, ``--set env.ls_window=300``,
``--set run.name=foo``; a value that is not valid TOML is taken as a string).

Files of earlier versions, with the learner's settings in ``[run]`` (``LEGACY_RUN_KEYS``), still
load to the same learner config, with a DeprecationWarning.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import shlex
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from experiments.errors import ConfigError

# The paper's evaluation protocol (section V-D), written once: episode i of an evaluation starts from
# env seed EVAL_SEED + i (so every policy flies the same episodes), and the summary windows are
# step numbers (1-based, inclusive).
EVAL_SEED = 1_000_000
BEGINNING_STEPS = (1, 75)  # the paper's "beginning of the trial"
TRANSIENT_STEPS = (3, 75)  # from the LS's first fix (step 3) on
STEADY_STEPS = (126, 200)  # steady state

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
ENV_ID = "rostrack/tracking-v0"  # == rostrack_mpe.ENV_ID; checked in tests (no import here: fast --help)
SECTIONS = ("run", "env", "algo", "eval")
TOP_LEVEL_KEYS = ("env_id",)
ALGORITHMS = ("ddpg", "td3", "sac")
BASELINES = ("predefined", "reference-orbit", "reference-orbit-clipped", "straight", "lead", "assignment", "predefined-truth")
RESIDUAL_BASES = ("", "predefined", "lead", "assignment")  # "" + rostrack_mpe.residual.RESIDUAL_BASES; checked in tests
ENV_PRESETS = ("test1", "test2a", "test2b")
# [algo] preset: the four learners the paper compares (section V-B), each an algorithm and the
# [algo] values Table I gives it; keys written beside the preset replace its values.
ALGO_PRESETS: dict[str, tuple[str, dict[str, Any]]] = {
    "ddpg": ("ddpg", {}),  # OU noise 0.5, decayed 0.9999 per episode: the DDPG defaults
    "td3": ("td3", {}),  # the same noise; target smoothing and delayed actor: the TD3 defaults
    "sacc": ("sac", {"alpha": 0.005, "autotune_alpha": False}),  # SAC(c): constant alpha
    "saca": ("sac", {"alpha": 0.05, "autotune_alpha": True}),  # SAC(a): tuned from 0.05 (public code)
}
NONE_WORDS = ("none", "null", "all")  # how TOML spells None for optional TrackingConfig and learner fields
# Before issue 12, [run] held eight of the learner's settings under these names: [run] key -> [algo]
# key. Such files (every older run folder's and shipped policy's config.toml) still load, with a
# DeprecationWarning and the old meanings of 0: checkpoint_every = 0 was the final checkpoint only
# (checkpoint_every_episodes = episodes), torch_threads = 0 torch's default (None).
LEGACY_RUN_KEYS = {
    "seed": "seed",
    "num_envs": "num_envs",
    "device": "device",
    "torch_threads": "torch_threads",
    "log_every": "log_every_episodes",
    "reward_window": "reward_window",
    "error_window": "error_window",
    "checkpoint_every": "checkpoint_every_episodes",
}
# each spelling of a learner setting -> the other one: a later source (a child config, a --set)
# that gives either replaces both of an earlier one
_OTHER_SPELLING = {
    **{("run", old): ("algo", new) for old, new in LEGACY_RUN_KEYS.items()},
    **{("algo", new): ("run", old) for old, new in LEGACY_RUN_KEYS.items()},
}


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class Spec:
    """Type and range of one config key; ``check`` returns the value or an 'allowed' phrase."""

    kind: str  # "int", "float", "str", "bool", "choice"
    low: float = -math.inf
    high: float = math.inf
    choices: tuple[str, ...] = ()
    low_open: bool = False  # the low bound itself is not allowed: (low, high]

    def allowed(self) -> str:
        if self.kind == "int":
            return _interval("an integer", self.low, self.high)
        if self.kind == "float":
            return _interval("a number", self.low, self.high, self.low_open)
        if self.kind == "bool":
            return "true or false"
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return "a string"

    def valid(self, value: Any) -> bool:
        if self.kind in ("int", "float"):
            allowed_types = (int,) if self.kind == "int" else (int, float)
            if isinstance(value, bool) or not isinstance(value, allowed_types):
                return False  # before any comparison: "ten" or None is refused, not a TypeError
            if self.kind == "float" and (not -1e300 < value < 1e300):
                return False  # nan, inf, and ints too large for a float
            above_low = value > self.low if self.low_open else value >= self.low
            return above_low and value <= self.high
        if self.kind == "bool":
            return isinstance(value, bool)
        if self.kind == "choice":
            return isinstance(value, str) and value in self.choices
        return isinstance(value, str)


def _interval(what: str, low: float, high: float, low_open: bool = False) -> str:
    def num(x: float) -> str:
        return str(int(x)) if float(x).is_integer() else f"{x:g}"

    if low == -math.inf and high == math.inf:
        return what
    if high == math.inf:
        return f"{what} {'>' if low_open else '>='} {num(low)}"
    if low == -math.inf:
        return f"{what} <= {num(high)}"
    return f"{what} in {'(' if low_open else '['}{num(low)}, {num(high)}]"


def _spec(kind: str, default: Any, **kw: Any) -> Any:
    return field(default=default, metadata={"spec": Spec(kind, **kw)})


@dataclass(frozen=True)
class RunSection:
    """[run]: one training run: its name and folder, algorithm, budget and evaluation cadence (the
    learner's own settings, seed included, are [algo]'s)."""

    name: str = _spec("str", "")  # run folder name under out_dir; defaults to the config file's stem
    algorithm: str = _spec("choice", "sac", choices=ALGORITHMS)
    episodes: int = _spec("int", 1000, low=1, high=10**9)  # total training episodes (all envs)
    # Wall-time budget: training stops at the first env step past it (the final checkpoint and
    # evaluation follow); it counts the learner's elapsed_s, the seconds spent training in all
    # sessions of the run (kept in every checkpoint, so a resume goes on counting). 0 = none.
    max_minutes: float = _spec("float", 0.0, low=0.0, high=10**7)
    eval_every: int = _spec("int", 0, low=0, high=10**9)  # episodes between periodic evaluations; 0 = none
    eval_episodes: int = _spec("int", 20, low=1, high=100_000)  # episodes of a periodic evaluation
    out_dir: str = _spec("str", "runs")
    # Residual actions (rostrack_mpe.residual): "" = the learner sets the heading change itself;
    # a base path ("predefined", "lead", "assignment") = its action, times residual_scale, is a
    # correction added to that path's.
    residual_base: str = _spec("choice", "", choices=RESIDUAL_BASES)
    # action = base + scale * learned; the same (0, 1] as rostrack_mpe.residual.check_scale
    residual_scale: float = _spec("float", 1.0, low=0.0, high=1.0, low_open=True)
    description: str = _spec("str", "")


@dataclass(frozen=True)
class EvalSection:
    """[eval]: the paper's protocol (section V-D)."""

    episodes: int = _spec("int", 100, low=1, high=1_000_000)
    steps: int = _spec("int", 200, low=1, high=100_000)
    seed: int = _spec("int", EVAL_SEED, low=0, high=2**31 - 1)  # episode i uses seed + i
    baseline: str = _spec("choice", "predefined", choices=BASELINES)  # reference of "relative change"
    bootstrap_reps: int = _spec("int", 2000, low=10, high=1_000_000)
    confidence: float = _spec("float", 0.95, low=0.5, high=0.999)
    batch_size: int = _spec("int", 1024, low=1, high=1_000_000)  # envs stepped together


# --------------------------------------------------------------------------- the config
@dataclass(frozen=True)
class RunConfig:
    """A validated run config; ``env`` is a ``TrackingConfig``, ``algo`` a plain mapping."""

    run: RunSection
    env: Any  # TrackingConfig
    algo: dict[str, Any]
    eval: EvalSection
    env_id: str = ENV_ID
    source: str = ""
    algo_preset: str = ""  # the [algo] preset it was built from ("" = none); ``algo`` holds its values

    @property
    def seed(self) -> int:
        """The run's seed: the learner's ``[algo] seed`` (its default where unset)."""
        from experiments.learners import learner_config

        return learner_config(self).seed

    def to_dict(self) -> dict[str, Any]:
        """Everything resolved, in TOML-able form (None written as "none")."""
        env = {k: ("none" if v is None else v) for k, v in self.env.to_dict().items()}
        return {
            "env_id": self.env_id,
            "run": dataclasses.asdict(self.run),
            "env": env,
            "algo": {**({"preset": self.algo_preset} if self.algo_preset else {}), **self.algo},
            "eval": dataclasses.asdict(self.eval),
        }

    def to_toml(self, header: str = "") -> str:
        return dump_toml(self.to_dict(), header=header)

    def with_overrides(self, overrides: Iterable[str]) -> RunConfig:
        raw = self.to_dict()
        for item in overrides:
            parts, value = parse_override(item)
            if parts == ["algo", "preset"] and value != self.algo_preset:
                raise ConfigError(
                    f"--set {item.strip()}: this resolved config holds its learner's values, so its preset cannot change; "
                    "pass the preset to the config file it came from"
                )
            apply_override(raw, item)
        return _from_dict_blaming_overrides(raw, self.source, self.run.name, overrides)

    def replace_sections(self, **changes: Mapping[str, Any]) -> RunConfig:
        """Return a copy with some keys of some sections changed (validated), e.g.
        ``cfg.replace_sections(run={"episodes": 10}, env={"depth_m": 200.0})``."""
        raw = self.to_dict()
        for section, values in changes.items():
            for key, value in values.items():
                _drop_other_spelling(raw, section, key)
                raw.setdefault(section, {})[key] = value
        return from_dict(raw, source=self.source, name_default=self.run.name)


def train_command(config: str | Path, sets: Iterable[str] = (), out_dir: str | None = None) -> str:
    """The ``rostrack train`` command line (shell-quoted) that trains ``config`` with ``--set``
    overrides ``sets`` into ``--out-dir`` ``out_dir`` (written into a run's provenance; plus
    ``--resume``, what an interrupted run prints)."""
    words = ["rostrack", "train", str(config), *(w for s in sets for w in ("--set", s))]
    if out_dir:
        words += ["--out-dir", out_dir]
    return shlex.join(words)


def resolve_config_path(path: str | Path) -> Path:
    """A file path, or the name of a shipped config (``quick``, ``test2b_saca``...)."""
    candidate = Path(path)
    if candidate.is_file():
        return candidate
    if candidate.exists():
        raise ConfigError(f"{path}: is not a file; expected a TOML run config")
    for name in (str(path), f"{path}.toml"):
        shipped = CONFIG_DIR / name
        if "/" not in str(path) and shipped.is_file():
            return shipped
    raise ConfigError(
        f"config {str(path)!r} not found; pass a TOML file or one of the shipped configs: {', '.join(shipped_configs())}"
    )


def shipped_configs() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def load_config(path: str | Path, overrides: Iterable[str] = ()) -> RunConfig:
    """Read, validate and override a TOML run config; errors name the file and the key.

    A config may start from another with a top-level ``extends = "NAME_OR_PATH"`` (a path relative
    to its own folder, or a shipped config's name): the parent's sections are read first (its own
    ``extends`` too) and the child's keys replace theirs key by key. ``[run] name`` is never
    inherited: without one the run is named after the child's file."""
    file = resolve_config_path(path)
    raw = _read_extended(file, ())
    for item in overrides:
        apply_override(raw, item, source=str(file))
    return _from_dict_blaming_overrides(raw, str(file), file.stem, overrides)


def _read_toml(file: Path) -> dict[str, Any]:
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{file}: cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{file}: invalid TOML: {exc}") from None


def _read_extended(file: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """The raw TOML of ``file`` merged over the config it ``extends`` (recursively); ``chain``
    holds the files that extend this one, to refuse a cycle."""
    if file.resolve() in chain:
        cycle = " -> ".join(str(f) for f in (*chain, file.resolve()))
        raise ConfigError(f"{file}: extends itself through {cycle}")
    raw = _read_toml(file)
    parent_name = raw.pop("extends", None)
    if parent_name is None:
        return raw
    if not isinstance(parent_name, str) or not parent_name.strip():
        raise ConfigError(f"{file}: extends = {parent_name!r} is invalid; allowed: a config file's path or a shipped config's name")
    siblings = [file.parent / parent_name, file.parent / f"{parent_name}.toml"]
    try:
        parent_file = next((f for f in siblings if f.is_file()), None) or resolve_config_path(parent_name)
    except ConfigError as exc:
        raise ConfigError(f"{file}: extends = {parent_name!r}: {exc}") from None
    merged = _read_extended(parent_file, (*chain, file.resolve()))
    merged.get("run", {}).pop("name", None)  # a run is named by its own file, never its parent's
    for key, value in raw.items():
        for name in value if isinstance(value, dict) else ():
            _drop_other_spelling(merged, key, name)
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    return merged


def loads_config(text: str, source: str = "<string>", overrides: Iterable[str] = ()) -> RunConfig:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML: {exc}") from None
    for item in overrides:
        apply_override(raw, item, source=source)
    return _from_dict_blaming_overrides(raw, source, Path(source).stem, overrides)


def _from_dict_blaming_overrides(raw: dict[str, Any], source: str, name_default: str, overrides: Iterable[str]) -> RunConfig:
    """``from_dict``, whose error names the ``--set`` item when the bad key came from one."""
    try:
        return from_dict(raw, source=source, name_default=name_default)
    except ConfigError as exc:
        message = str(exc)
        for item in overrides:
            parts, _ = parse_override(item)
            section, key = (f"[{parts[0]}] ", parts[1]) if len(parts) == 2 else ("", parts[0])
            blamed = (f"{section}{key} ", f"{section}{key}=", f"{section}unknown key {key!r}")
            if any(message.startswith(f"{source}: {start}") for start in blamed):
                raise ConfigError(f"--set {item.strip()}: {message[len(source) + 2:]}") from None
        raise


def default_config(**sections: Mapping[str, Any]) -> RunConfig:
    """Defaults everywhere, with optional section values: ``default_config(env={"depth_m": 200})``."""
    return from_dict({k: dict(v) for k, v in sections.items()}, source="<defaults>", name_default="run")


def from_dict(raw: Mapping[str, Any], source: str = "<dict>", name_default: str = "run") -> RunConfig:
    """Validate a parsed TOML mapping into a ``RunConfig``."""
    from rostrack_mpe.config import TrackingConfig  # deferred: keeps `rostrack --help` fast

    allowed_top = list(SECTIONS) + list(TOP_LEVEL_KEYS)
    for key, value in raw.items():
        if key not in allowed_top:
            raise ConfigError(f"{source}: unknown top-level key {key!r}{_suggest(key, allowed_top)}; allowed: {', '.join(allowed_top)}")
        if key in SECTIONS and not isinstance(value, Mapping):
            raise ConfigError(f"{source}: {key!r} must be a [{key}] table, got {type(value).__name__}")
    env_id = raw.get("env_id", ENV_ID)
    if env_id != ENV_ID:
        raise ConfigError(
            f"{source}: env_id = {env_id!r} is a config for another env version; this rostrack provides {ENV_ID!r}"
        )
    run_values, algo = dict(raw.get("run", {})), dict(raw.get("algo", {}))
    algo_preset = algo.pop("preset", None)
    if algo_preset is not None:
        if algo_preset not in ALGO_PRESETS:
            raise ConfigError(
                f"{source}: [algo] preset = {algo_preset!r} is invalid; allowed: one of {', '.join(repr(p) for p in ALGO_PRESETS)}"
            )
        algorithm, preset_values = ALGO_PRESETS[algo_preset]
        if run_values.setdefault("algorithm", algorithm) != algorithm:
            raise ConfigError(
                f"{source}: [run] algorithm = {run_values['algorithm']!r} contradicts [algo] preset = {algo_preset!r} "
                f"(a {algorithm} preset); allowed: {algorithm!r}, or no [run] algorithm"
            )
        algo = {**preset_values, **algo}
    legacy = {old: run_values.pop(old) for old in LEGACY_RUN_KEYS if old in run_values}
    run = _section(RunSection, "run", run_values, source)
    algo.update(_legacy_learner_settings(legacy, algo, run.episodes, source))
    if not run.name:
        run = dataclasses.replace(run, name=name_default)
    _check_name(run.name, source)
    if run.residual_scale != 1.0 and not run.residual_base:
        raise ConfigError(f"{source}: [run] residual_scale = {run.residual_scale!r} needs residual_base (allowed: {', '.join(map(repr, RESIDUAL_BASES[1:]))})")
    evaluation = _section(EvalSection, "eval", raw.get("eval", {}), source)
    env = _env_section(TrackingConfig, dict(raw.get("env", {})), source)
    algo = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in algo.items()}
    return RunConfig(run=run, env=env, algo=algo, eval=evaluation, env_id=env_id, source=source, algo_preset=algo_preset or "")


def _legacy_learner_settings(legacy: Mapping[str, Any], algo: Mapping[str, Any], episodes: int, source: str) -> dict[str, Any]:
    """The ``[algo]`` settings of the old ``[run]`` keys ``legacy`` (``LEGACY_RUN_KEYS``), with one
    DeprecationWarning naming each key's new spelling; a setting given in both places is an error."""
    settings, spelled = {}, []
    for old, value in legacy.items():
        new = LEGACY_RUN_KEYS[old]
        if new in algo:
            raise ConfigError(f"{source}: [run] {old} and [algo] {new} are the same learner setting; keep [algo] {new} only")
        if old == "checkpoint_every" and value == 0:
            value = episodes
        elif old == "torch_threads" and value == 0:
            value = None
        settings[new] = value
        spelled.append(f"[run] {old} is deprecated; write [algo] {new} = " + ('"none"' if value is None else repr(value).replace("'", '"')))
    if spelled:
        warnings.warn(f"{source}: {'; '.join(spelled)}", DeprecationWarning, stacklevel=4)
    return settings


def _drop_other_spelling(raw: dict[str, Any], section: str, key: str) -> None:
    """Before ``raw[section][key]`` is set, drop the learner setting's other spelling (old ``[run]``
    or new ``[algo]``), which it replaces."""
    other = _OTHER_SPELLING.get((section, key))
    if other and isinstance(raw.get(other[0]), dict):
        raw[other[0]].pop(other[1], None)


def _check_name(name: str, source: str) -> None:
    bad = set(name) & set('/\\:*?"<>| \t\n')
    if bad or not name.isprintable() or name in (".", "..") or name.startswith("."):
        raise ConfigError(
            f"{source}: [run] name = {name!r} is invalid; allowed: letters, digits, '-', '_', '.' (not leading), no spaces or slashes"
        )


def _section(cls: type, section: str, values: Mapping[str, Any], source: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in values.items():
        if key not in fields:
            hint = _suggest(key, fields)
            close = difflib.get_close_matches(key, [*fields, *LEGACY_RUN_KEYS], n=1) if section == "run" else []
            if close and close[0] in LEGACY_RUN_KEYS:  # a learner setting, now in [algo]
                hint = f" (did you mean [algo] {LEGACY_RUN_KEYS[close[0]]!r}?)"
            raise ConfigError(f"{source}: [{section}] unknown key {key!r}{hint}; allowed: {', '.join(fields)}")
        spec: Spec = fields[key].metadata["spec"]
        if spec.kind == "float" and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not spec.valid(value):
            raise ConfigError(f"{source}: [{section}] {key} = {value!r} is invalid; allowed: {spec.allowed()}")
    converted = {
        k: float(v) if fields[k].metadata["spec"].kind == "float" else v for k, v in values.items()
    }
    return cls(**converted)


def _env_section(tracking_config: type, values: dict[str, Any], source: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(tracking_config)}
    preset = values.pop("preset", None)
    allowed = ["preset", *fields]
    for key in values:
        if key not in fields:
            raise ConfigError(
                f"{source}: [env] unknown key {key!r}{_suggest(key, allowed)}; allowed: {', '.join(allowed)}"
            )
    for key, value in list(values.items()):
        optional = "None" in str(fields[key].type)
        if optional and isinstance(value, str) and value.lower() in NONE_WORDS:
            values[key] = None
        elif "float" in str(fields[key].type) and isinstance(value, int) and not isinstance(value, bool):
            values[key] = float(value)
    if preset is not None and preset not in ENV_PRESETS:
        raise ConfigError(
            f"{source}: [env] preset = {preset!r} is invalid; allowed: one of {', '.join(repr(p) for p in ENV_PRESETS)}"
        )
    try:
        if preset is not None:
            return tracking_config.preset(preset, **values)
        return tracking_config(**values)
    except (TypeError, ValueError) as exc:
        message = str(exc).replace("TrackingConfig.", "")
        raise ConfigError(f"{source}: [env] {message}") from None


def _suggest(key: str, options: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


# --------------------------------------------------------------------------- overrides
def parse_override(item: str, source: str = "--set") -> tuple[list[str], Any]:
    """``"section.key=value"`` -> (["section", "key"], value parsed as TOML, else the raw string)."""
    if "=" not in item:
        raise ConfigError(f"{source} {item!r}: expected section.key=value (e.g. run.episodes=50)")
    key, text = item.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".")]
    if any(not p for p in parts) or len(parts) > 2:
        raise ConfigError(f"{source} {item!r}: expected section.key=value with section one of {', '.join(SECTIONS)}")
    if len(parts) == 1 and parts[0] not in TOP_LEVEL_KEYS:
        raise ConfigError(
            f"{source} {item!r}: a key needs its section: one of {', '.join(s + '.' + parts[0] for s in SECTIONS)}"
        )
    if len(parts) == 2 and parts[0] not in SECTIONS:
        raise ConfigError(
            f"{source} {item!r}: unknown section {parts[0]!r}{_suggest(parts[0], SECTIONS)}; allowed: {', '.join(SECTIONS)}"
        )
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return parts, value


def apply_override(raw: dict[str, Any], item: str, source: str = "--set") -> None:
    parts, value = parse_override(item, source="--set")
    if len(parts) == 1:
        raw[parts[0]] = value
        return
    section = raw.setdefault(parts[0], {})
    if not isinstance(section, dict):
        raise ConfigError(f"{source}: {parts[0]!r} must be a table")
    _drop_other_spelling(raw, *parts)
    section[parts[1]] = value


# --------------------------------------------------------------------------- writing
def dump_toml(data: Mapping[str, Any], header: str = "") -> str:
    """TOML text of a config mapping (written by ``tomli_w``, so any string, control characters
    included, reads back as written); ``header`` becomes comment lines. None is written as "none",
    which the loader reads back as None."""
    import tomli_w

    comments = []
    for line in header.splitlines():
        printable = "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in line)
        comments.append(f"# {printable}" if printable else "#")
    body = tomli_w.dumps(_plain(dict(data)))
    return "\n".join(comments) + ("\n\n" if comments else "") + body


def _plain(value: Any) -> Any:
    """``value`` with None as "none", tuples as lists and numpy scalars as Python ones."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None:
        return "none"
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return value.item()
    return value

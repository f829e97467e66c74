"""Schedules as pure functions of the number of finished env-episodes (as the paper counts them).

A schedule holds no mutable state: its value after ``e`` episodes is ``schedule(e)``, so a resumed
run picks up the same values from the saved episode counter, and the checkpoint stores only the
schedule's parameters (inside the config).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

BATCH_GROWTH_RULES = ("multiply", "add", "constant")


@dataclass(frozen=True)
class BatchSizeSchedule:
    """Batch size ``initial`` changed every ``every_episodes`` episodes, capped at ``maximum``.

    growth:
      ``"multiply"``: initial * factor^k after k intervals (paper Table I footnote: 32, doubling every
      200,000 episodes up to 2048, after Smith et al. 2018 "Don't decay the learning rate, increase
      the batch size");
      ``"add"``: initial + factor * k;
      ``"constant"``: always ``initial``.
    """

    initial: int = 32
    growth: str = "multiply"
    factor: float = 2.0
    every_episodes: int = 200_000
    maximum: int = 2048

    def __post_init__(self) -> None:
        if self.growth not in BATCH_GROWTH_RULES:
            raise ValueError(f"batch_size.growth must be one of {BATCH_GROWTH_RULES}, got {self.growth!r}")
        if not isinstance(self.initial, int) or self.initial < 1:
            raise ValueError(f"batch_size.initial must be an integer >= 1, got {self.initial!r}")
        if not isinstance(self.maximum, int) or self.maximum < self.initial:
            raise ValueError(f"batch_size.maximum must be an integer >= initial ({self.initial}), got {self.maximum!r}")
        if not isinstance(self.every_episodes, int) or self.every_episodes < 1:
            raise ValueError(f"batch_size.every_episodes must be an integer >= 1, got {self.every_episodes!r}")
        low = 1.0 if self.growth == "multiply" else 0.0
        numeric = isinstance(self.factor, (int, float)) and not isinstance(self.factor, bool)
        if not (numeric and math.isfinite(self.factor) and self.factor >= low):
            raise ValueError(
                f"batch_size.factor must be a finite number >= {low} for growth={self.growth!r}, got {self.factor!r}"
            )

    @classmethod
    def constant(cls, batch_size: int) -> BatchSizeSchedule:
        return cls(initial=batch_size, growth="constant", maximum=batch_size)

    @classmethod
    def coerce(cls, value: Any) -> BatchSizeSchedule:
        """Accept a schedule, an int (constant batch) or a dict of fields (as saved in a checkpoint)."""
        if isinstance(value, cls):
            return value
        if isinstance(value, bool):
            raise ValueError(f"batch_size must be an int, a dict or a BatchSizeSchedule, got {value!r}")
        if isinstance(value, int):
            return cls.constant(value)
        if isinstance(value, dict):
            known = [f.name for f in dataclasses.fields(cls)]
            unknown = sorted(set(value) - set(known))
            if unknown:
                raise ValueError(f"batch_size has unknown field(s) {unknown}; allowed: {known}")
            return cls(**value)
        raise ValueError(f"batch_size must be an int, a dict or a BatchSizeSchedule, got {value!r}")

    def __call__(self, episodes: int) -> int:
        k = episodes // self.every_episodes
        if self.growth == "multiply":
            if self.factor == 1.0 or k == 0:
                return self.initial
            # the cap is reached after ceil(log(maximum / initial) / log(factor)) intervals; test
            # against it first, since factor**k overflows a float for large k
            if k >= math.ceil(math.log(self.maximum / self.initial) / math.log(self.factor)):
                return self.maximum
            return min(int(self.initial * self.factor**k), self.maximum)
        if self.growth == "add":
            return int(min(self.initial + self.factor * k, self.maximum))
        return self.initial

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ExponentialDecay:
    """``initial * rate ** (episodes // every_episodes)`` (exploration noise: 0.5, 0.9999 per episode, Table I)."""

    initial: float = 0.5
    rate: float = 0.9999
    every_episodes: int = 1

    def __call__(self, episodes: int) -> float:
        return self.initial * self.rate ** (episodes // self.every_episodes)

"""What the checkpoint and fault tests share: the tiny learner settings and an exact tree compare."""

import numpy as np
import torch

# A target-match learner that checkpoints, logs and updates within a few seconds.
TINY_LEARNER = {
    "env_id": "target-match",
    "seed": 3,
    "buffer_size": 4096,
    "batch_size": 32,
    "random_episodes": 16,
    "update_every_episodes": 8,
    "updates_per_round": 4,
    "log_every_episodes": 40,
}


def assert_tree_equal(a, b, path="state"):
    """Nested dicts / lists / tensors / arrays equal bit for bit (the failing path is named)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_tree_equal(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_tree_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), path
    else:
        assert a == b, path

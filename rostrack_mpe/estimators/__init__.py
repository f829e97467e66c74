"""Target estimators behind one interface, chosen by ``TrackingConfig.estimator``.

Each estimator is one module of this package holding one ``Estimator`` subclass (base.py says
what an estimator must provide). To add one, write ``rostrack_mpe/estimators/<name>.py`` and add
one line to ``ESTIMATORS`` below; the config, the world, the observation and the renderer pick it
up from there. Modules are imported on first use, so importing the config stays cheap.
"""

from __future__ import annotations

import importlib

from rostrack_mpe.estimators.base import Estimator

# name -> "module:class". "ls": paper section III-E; "ekf", "pf": tracking filters for moving targets.
ESTIMATORS: dict[str, str] = {
    "ls": "rostrack_mpe.estimators.ls:LeastSquaresEstimator",
    "ekf": "rostrack_mpe.estimators.ekf:ExtendedKalmanFilter",
    "pf": "rostrack_mpe.estimators.pf:ParticleFilter",
}


def estimator_class(name: str) -> type[Estimator]:
    """The ``Estimator`` subclass registered as ``name``."""
    if name not in ESTIMATORS:
        raise ValueError(f"estimator={name!r} is invalid; allowed: {', '.join(map(repr, ESTIMATORS))}")
    module, cls = ESTIMATORS[name].split(":")
    return getattr(importlib.import_module(module), cls)


__all__ = ["ESTIMATORS", "Estimator", "estimator_class"]

"""Online estimators of the sensorimotor Jacobian Â (m × n).

=================  ==========================================================
``Broyden``        Â ← Â + Γ (δ − Âu) uᵀ / uᵀu
``GradientDescent``  descent on V = γ/2 ‖Âu − δ‖²
``KalmanBroyden``  Kalman filter on vec(Â) (optionally with y), multi-sensor
``Distributed``    self-organising units {x̄ˡ, Âˡ}, costs Wˡ (or V + Wˡ)
``Parametric``     y = L(x)π, descent on U over a window
=================  ==========================================================

:mod:`sensorimotor.estimation.registry` builds them by method name (``build``).
"""

from __future__ import annotations

from typing import Any

from sensorimotor.estimation.base import COUNTERS, Estimator, Update, load_state, save_state
from sensorimotor.estimation.distributed import (
    Distributed,
    grid_centres,
    kohonen_centres,
    random_centres,
)
from sensorimotor.estimation.instantaneous import Broyden, GradientDescent
from sensorimotor.estimation.kalman import KalmanBroyden, KalmanBroydenReference
from sensorimotor.estimation.parametric import (
    AffineRegressor,
    Parametric,
    regressor_from_spec,
)
from sensorimotor.estimation.registry import METHODS, Method, build, method

#: Estimator classes by their ``kind`` (the ``type`` field of ``state()``).
ESTIMATORS: dict[str, type[Estimator]] = {
    cls.kind: cls
    for cls in (
        Broyden,
        GradientDescent,
        KalmanBroyden,
        KalmanBroydenReference,
        Distributed,
        Parametric,
    )
}


def from_state(state: dict[str, Any]) -> Estimator:
    """Rebuild any estimator from its ``state()``, dispatching on ``state["type"]``."""
    kind = state.get("type") if isinstance(state, dict) else None
    if kind not in ESTIMATORS:
        raise ValueError(f"state.type: expected one of {sorted(ESTIMATORS)}, got {kind!r}")
    return ESTIMATORS[kind].from_state(state)


def load(path) -> Estimator:
    """Read any estimator saved with ``Estimator.save``."""
    return from_state(load_state(path))


__all__ = [
    "COUNTERS",
    "ESTIMATORS",
    "METHODS",
    "AffineRegressor",
    "Broyden",
    "Distributed",
    "Estimator",
    "GradientDescent",
    "KalmanBroyden",
    "KalmanBroydenReference",
    "Method",
    "Parametric",
    "Update",
    "build",
    "from_state",
    "grid_centres",
    "kohonen_centres",
    "load",
    "method",
    "random_centres",
    "regressor_from_spec",
    "save_state",
]

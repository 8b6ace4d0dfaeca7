"""The estimation methods by name: each maps to its constructor and its defaults.

    est = build("kalman", A0, priors=scene.priors, noise=σ²)

The defaults are the table in :mod:`sensorimotor.defaults`, completed from the scene's
priors (``min_step``; the Kalman method's ``P0`` and ``process_noise``; the box the
distributed units tile).  What an estimator can do is its class's to declare, not the
caller's to guess (see :class:`~sensorimotor.estimation.base.Estimator`): ``needs_x``,
``whole_vector``, ``can_inflate``.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorimotor import defaults
from sensorimotor.estimation.base import Estimator
from sensorimotor.estimation.distributed import Distributed, grid_centres
from sensorimotor.estimation.instantaneous import Broyden, GradientDescent
from sensorimotor.estimation.kalman import KalmanBroyden
from sensorimotor.estimation.parametric import AffineRegressor, Parametric


@dataclass(frozen=True)
class Method:
    """One estimation method the estimator service offers.

    Attributes
    ----------
    name : str
    cls : type
        Its estimator class (the one whose constructor ``params`` are checked against).
    defaults : callable
        ``defaults(priors) -> dict``: its parameters before any the caller gives.
    make : callable
        ``make(A0, p, priors, context) -> Estimator``, with ``p`` the merged parameters.
    extras : tuple of str
        Parameters the method takes that are not its class's (the distributed ``grid``).
    """

    name: str
    cls: type[Estimator]
    defaults: Callable[[Any], dict[str, Any]]
    make: Callable[..., Estimator]
    extras: tuple[str, ...] = ()


#: Most units a distributed method may have, the network's own bound (a grid of 10 000
#: per axis was a MemoryError that stopped the estimator), and the most per axis.
MAX_UNITS, MAX_GRID = Distributed.MAX_UNITS, 20


def _kalman(A0, p, priors, ctx) -> Estimator:
    m, n = A0.shape
    for k in ("P0", "process_noise"):
        if isinstance(p[k], list):
            if len(p[k]) != n:
                raise ValueError(f"{k}: expected {n} variances (one per task coordinate)")
            p[k] = np.diag(np.asarray(p[k], dtype=float))
    return KalmanBroyden(m, n, measurement_noise=ctx["noise"], A0=A0, **p)


def _units(A0, p, priors, ctx, combined: bool) -> Estimator:
    m, n = A0.shape
    lo, hi = (np.asarray(b, dtype=float) for b in priors.box)
    grid = p.pop("grid")
    if isinstance(grid, bool) or not isinstance(grid, int) or not 1 <= grid <= MAX_GRID:
        raise ValueError(f"grid: expected an integer in [1, {MAX_GRID}], got {grid!r}")
    if grid**n > MAX_UNITS:
        raise ValueError(f"grid: {grid}^{n} units, more than the {MAX_UNITS} allowed")
    centres = grid_centres(lo, hi, [grid] * n)
    # distances in units of the box's widths: metres and radians weigh alike
    p.setdefault("scale", (hi - lo).tolist())
    return Distributed(centres, m, A0=A0, combined=combined, **p)


def _parametric(A0, p, priors, ctx) -> Estimator:
    m, n = A0.shape
    # The scene's structure: which coordinates each feature depends on (the ultrasound
    # model: Hooke's law for φ, ω from the rotation); else all of them.
    reg = ctx.get("regressor") or AffineRegressor(n, [range(n)] * m, features=ctx["features"])
    # π per feature: [offset, A_i,S_i, 0 for each folded |x_j| (a slope that A0 cannot
    # give: its sign flips at 0)], the offset making L(x)π = y now; with no state known
    # yet, the first observation sets the offsets (seed).
    unknown = ctx.get("x") is None or ctx.get("y") is None
    x = np.zeros(n) if ctx.get("x") is None else np.asarray(ctx["x"], dtype=float)
    y = A0 @ x if ctx.get("y") is None else np.asarray(ctx["y"], dtype=float)
    lo, hi = (np.asarray(b, dtype=float) for b in priors.box)
    p.setdefault("x_scale", (hi - lo).tolist())  # (rls: a slope's prior over its range)
    p.setdefault("measurement_noise", ctx["noise"].tolist())
    folded = getattr(reg, "folded", [[] for _ in reg.inputs])
    pi0 = np.concatenate(
        [
            [y[i] - A0[i, S] @ x[S], *A0[i, S], *np.zeros(len(F))]
            for i, (S, F) in enumerate(zip(reg.inputs, folded, strict=True))
        ]
    )
    return Parametric(reg, pi0, seed=unknown, **p)


def _with(method: str, **scene_derived) -> dict[str, Any]:
    return {**defaults.METHODS[method], **scene_derived}


def _units_method(name: str, combined: bool) -> Method:
    """The distributed units, minimising Wˡ; or, ``combined``, the winner Hˡ = V + Wˡ."""
    return Method(
        name,
        Distributed,
        lambda pr: _with(name, min_step=pr.min_step, grid=pr.grid),
        lambda A0, p, pr, ctx: _units(A0, p, pr, ctx, combined=combined),
        extras=("grid",),
    )


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "broyden",
            Broyden,
            lambda pr: _with("broyden", min_step=pr.min_step),
            lambda A0, p, pr, ctx: Broyden(*A0.shape, A0=A0, **p),
        ),
        Method(
            "gradient",
            GradientDescent,
            lambda pr: _with("gradient", min_step=pr.min_step),
            lambda A0, p, pr, ctx: GradientDescent(*A0.shape, A0=A0, **p),
        ),
        Method(
            "kalman",
            KalmanBroyden,
            lambda pr: _with("kalman", P0=list(pr.P0), process_noise=list(pr.Q)),
            _kalman,
        ),
        _units_method("distributed", combined=False),
        Method(
            "parametric",
            Parametric,
            lambda pr: _with("parametric", min_excitation=pr.min_step),
            _parametric,
        ),
        _units_method("combined", combined=True),
    )
}

#: Constructor arguments the registry sets itself, never from ``params``.
_OWN = {"self", "m", "n", "A0", "measurement_noise", "centres", "regressor", "pi0", "combined"}


def method(name: str) -> Method:
    """The method called ``name``; ValueError naming it otherwise."""
    if name not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {name!r}")
    return METHODS[name]


#: Bounds of the parameters that set how much work one update does, or how much an
#: estimator holds: ``iterations`` of 1e9 once held the robot for 31 s, until the
#: watchdog ended the estimator.  Integers, inclusive.
WORK_LIMITS = {
    "iterations": (1, 1000),
    "window": (1, 10_000),
    "inflate_after": (1, 10_000),
    "order": (1, 2),
}


def _check_work(given: dict[str, Any]) -> None:
    for key, (lo, hi) in WORK_LIMITS.items():
        if key in given:
            v = given[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or v != int(v):
                raise ValueError(f"params.{key}: expected an integer {lo} to {hi}, got {v!r}")
            if not lo <= v <= hi:
                raise ValueError(f"params.{key}: expected {lo} to {hi}, got {v:g}")
            given[key] = int(v)


def parameters(name: str, given: dict[str, Any], priors) -> dict[str, Any]:
    """The method's defaults overridden by ``given``; ValueError naming any parameter the
    method does not take, or one beyond its bounds (:data:`WORK_LIMITS`,
    :data:`MAX_UNITS`)."""
    spec = method(name)
    base = spec.defaults(priors)
    allowed = (set(inspect.signature(spec.cls).parameters) - _OWN) | set(base) | set(spec.extras)
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ValueError(
            f"params: {', '.join(unknown)} not parameters of {name} "
            f"(expected some of {', '.join(sorted(allowed))})"
        )
    given = dict(given)
    _check_work(given)
    return {**base, **given}


def build(
    name: str,
    A0,
    *,
    priors,
    noise: np.ndarray,
    params: dict[str, Any] | None = None,
    features=None,
    regressor=None,
    x=None,
    y=None,
) -> Estimator:
    """An estimator for method ``name``, starting from the Jacobian ``A0`` (m, n).

    Parameters
    ----------
    priors : EstimatorPriors
        The scene's (``min_step``, ``P0``, ``Q``, ``box``).
    noise : ndarray, shape (m,)
        Measurement variance per feature (the Kalman method's default).
    params : dict, optional
        Overrides of the method's defaults (ValueError naming an unknown one).
    features : list of str, optional
        Feature names (the parametric model's regressor names its parameters by them).
    regressor : AffineRegressor, optional
        The scene's structure for the parametric model; default affine in all of x.
    x, y : array_like, optional
        The configuration and features now: they seed the parametric model so that
        L(x)π = y and ∂(Lπ)/∂x = A0.
    """
    A0 = np.asarray(A0, dtype=float)
    p = parameters(name, dict(params or {}), priors)
    m = A0.shape[0]
    context = {
        "noise": noise,
        "features": list(features) if features is not None else [f"y{i}" for i in range(m)],
        "regressor": regressor,
        "x": x,
        "y": y,
    }
    return method(name).make(A0, p, priors, context)

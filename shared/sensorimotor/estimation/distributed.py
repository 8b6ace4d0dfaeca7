"""Distributed estimation: a self-organising network of local Jacobians (Kohonen).

N units zˡ = {x̄ˡ, Âˡ} are spread over the configuration space.  Each buffered sample
j = (x_j, u_j, δ_j) weighs on unit l by a Gaussian neighbourhood, and unit l minimises::

    Wˡ = γ/2 Σ_j hˡʲ ‖Âˡ u_j − δ_j‖²,     hˡʲ = exp(−‖x̄ˡ − x_j‖² / 2σ²)
    ∂Wˡ/∂Âˡ = γ Σ_j hˡʲ (Âˡ u_j − δ_j) u_jᵀ

The buffer of samples is kept exactly, and in O(N(n² + mn)) memory, by each unit's
sufficient statistics of that quadratic cost, Mˡ = Σ_j hˡʲ u_j u_jᵀ and
Bˡ = Σ_j hˡʲ δ_j u_jᵀ, so that Wˡ = γ/2 tr(Âˡ Mˡ Âˡᵀ) − γ tr(Âˡ Bˡᵀ) + const.  A finite
window of raw samples would not do: once it held only distant samples, a unit would be
fitted to them (however small their weight) and forget its own region.

At run time the unit nearest to x supplies Â.  With ``combined=True`` the winner w
minimises the paper's combined cost of the newest sample (u, δ) and its neighbourhood::

    Hʷ = V + Wʷ,     V = γ_V/2 ‖Âʷ u − δ‖²
    ∂Hʷ/∂Âʷ = γ_V (Âʷ u − δ) uᵀ + γ (Âʷ Mʷ − Bʷ)

by the same solver as W: a gradient step normalised by the curvature bound
γ_V uᵀu + γ tr Mʷ, or the closed form Âʷ = (γ Bʷ + γ_V δ uᵀ)(γ Mʷ + γ_V u uᵀ)⁻¹ (with the
ridge).  V is not accumulated: it weighs the newest sample once more, by γ_V/γ
(``instant_weight``) against everything the unit holds, so a fresh unit follows the
newest motion as Broyden would and a well-informed one hardly moves for one noisy sample.
Units far from the data receive weights hˡʲ ≈ 0 and keep what they learned: the network
remembers regions visited long ago, which a single global estimate cannot.

**Exploration and placement.**  The paper places the units "at key end-effector poses"
after "local sensory observations" are collected.  :meth:`Distributed.begin_exploration`
starts keeping every sample (x̄_j, u_j, δ_j) as well as learning from it;
:meth:`Distributed.place` then moves the units onto the poses actually visited, by
Kohonen's map over the samples' midpoints (in scaled coordinates), and refits every unit
from the kept samples with its new neighbourhood.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.estimation.base import Estimator, Update, readonly
from sensorimotor.estimation.instantaneous import step_floor

SOLVERS = ("gradient", "lstsq")


def grid_centres(lower, upper, counts) -> np.ndarray:
    """Centres on a regular grid, shape (prod(counts), n)."""
    lower = check.vector("lower", lower)
    upper = check.vector("upper", upper, lower.size)
    counts = [check.dimension("counts", int(c)) for c in np.atleast_1d(counts)]
    if len(counts) == 1:
        counts = counts * lower.size
    if len(counts) != lower.size:
        raise ValueError(f"counts: expected {lower.size} entries, got {len(counts)}")
    axes = [np.linspace(lo, hi, c) for lo, hi, c in zip(lower, upper, counts, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, lower.size)


def random_centres(lower, upper, count: int, seed: int = 0) -> np.ndarray:
    """``count`` centres drawn uniformly in the box [lower, upper], shape (count, n)."""
    lower = check.vector("lower", lower)
    upper = check.vector("upper", upper, lower.size)
    count = check.dimension("count", count)
    return np.random.default_rng(seed).uniform(lower, upper, size=(count, lower.size))


def kohonen_centres(
    samples, shape, epochs: int = 20, seed: int = 0, final_width: float = 0.5
) -> np.ndarray:
    """Place centres by Kohonen's self-organising map over ``samples`` (k, n).

    The units form a lattice of ``shape`` (e.g. (5, 5)); for each sample the winner c and
    its lattice neighbours move towards it, ``x̄ˡ ← x̄ˡ + ε g(l, c) (x − x̄ˡ)``, with the
    rate ε and the lattice neighbourhood g shrinking over the epochs, to a width of
    ``final_width`` lattice steps (a small one ends as k-means: each centre at the mean
    of the samples it wins, not pulled along the lattice towards its neighbours').

    Returns
    -------
    ndarray, shape (prod(shape), n)
    """
    X = check.matrix("samples", samples, (None, None))
    shape = tuple(check.dimension("shape", int(s)) for s in np.atleast_1d(shape))
    rng = np.random.default_rng(seed)
    lattice = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1)
    lattice = lattice.reshape(-1, len(shape)).astype(float)
    C = X[rng.choice(X.shape[0], size=lattice.shape[0], replace=X.shape[0] < lattice.shape[0])]
    C = C + 1e-6 * rng.standard_normal(C.shape)
    steps = max(1, epochs) * X.shape[0]
    width0 = max(shape) / 2.0
    t = 0
    for _ in range(max(1, epochs)):
        for x in X[rng.permutation(X.shape[0])]:
            frac = t / steps
            eps = 0.5 * (0.02 / 0.5) ** frac
            width = width0 * (final_width / width0) ** frac
            c = np.argmin(((C - x) ** 2).sum(1))
            g = np.exp(-((lattice - lattice[c]) ** 2).sum(1) / (2 * width * width))
            # x̄ˡ ← x̄ˡ + ε g(l, c) (x − x̄ˡ)
            C += eps * g[:, None] * (x - C)
            t += 1
    return C


def _spacing(C: np.ndarray, scale: np.ndarray) -> float:
    """The median distance from each centre to its nearest, in units of ``scale``.

    By blocks of rows, so that it holds about 2²² numbers at once whatever N is: the
    whole N × N × n difference at once asked 107 GiB for a snapshot of 60 000 units."""
    N = C.shape[0]
    Cs = C / scale
    block = max(1, (1 << 22) // max(1, N * C.shape[1]))
    nearest = np.empty(N)
    for i in range(0, N, block):
        d2 = ((Cs[i : i + block, None] - Cs[None]) ** 2).sum(-1)
        d2[np.arange(d2.shape[0]), np.arange(i, i + d2.shape[0])] = np.inf  # not itself
        nearest[i : i + block] = d2.min(1)
    return float(np.median(np.sqrt(nearest)))


class Distributed(Estimator):
    """A network of units {x̄ˡ, Âˡ}, each fitting the samples near its centre.

    Parameters
    ----------
    centres : array_like, shape (N, n)
        Unit centres x̄ˡ (see :func:`grid_centres`, :func:`random_centres`,
        :func:`kohonen_centres`).
    m : int
        Number of features.
    sigma : float, optional
        Neighbourhood width σ, in scaled units (see ``scale``); by default the median
        distance between nearest centres.
    scale : array_like, shape (n,), optional
        Length of each coordinate's unit: distances are ‖(x̄ − x) / scale‖, so that metres
        and radians weigh alike (the estimator service uses the box's widths).  Default 1.
    rate : float
        Step of the gradient on Wˡ, normalised by tr Mˡ (converges for 0 < rate < 2).
    A0 : array_like, shape (m, n), optional
        Initial estimate of every unit.
    combined : bool
        The winner minimises Hʷ = V + Wʷ instead of Wʷ (see the module's docstring).
    instant_weight : float
        γ_V/γ, the weight of V against W in H (1: the paper's H = V + W).
    solver : {"gradient", "lstsq"}
        A gradient step on Wˡ per sample, or its closed-form weighted least-squares
        minimiser with a ridge towards A0.
    forget : float
        Forgetting factor λ of the statistics, applied to a unit in proportion to the
        weight of each new sample it receives (1 never forgets).
    ridge : float
        Ridge of the least-squares solver towards the current Âˡ, relative to the mean
        ‖u_j‖² (0.01: a hundredth of one sample's information).
    cutoff : float
        Neighbourhood radius in units of σ; samples farther from a unit do not move it.
    placement_rate : float
        Online Kohonen rate moving the winning centre towards x (0 keeps centres fixed).
    min_step : float, optional
        Smallest ‖u‖ that updates; by default ``RELATIVE_MIN_STEP`` of the RMS motion
        learned from (see :mod:`~sensorimotor.estimation.instantaneous`).
    """

    kind = "distributed"
    needs_x = True
    whole_vector = True
    can_place = True
    #: Most samples an exploration keeps (the oldest go first beyond it).
    EXPLORE_CAPACITY = 20_000
    #: Most units a network may have (a placement makes no more; the registry's grids
    #: are held to it).
    MAX_UNITS = 20_000

    def __init__(
        self,
        centres,
        m: int,
        sigma: float | None = None,
        rate: float = 0.5,
        A0=None,
        combined: bool = False,
        instant_weight: float = 1.0,
        solver: str = "gradient",
        forget: float = 0.999,
        ridge: float = 0.01,
        cutoff: float = 3.0,
        placement_rate: float = 0.0,
        min_step: float | None = None,
        scale=None,
    ):
        C = check.matrix("centres", centres, (None, None))
        if not 1 <= C.shape[0] <= self.MAX_UNITS:
            raise ValueError(f"centres: {C.shape[0]} units, expected 1 to {self.MAX_UNITS}")
        super().__init__(m, C.shape[1])
        w = np.ones(self.n) if scale is None else check.vector("scale", scale, self.n)
        if not (w > 0).all():
            raise ValueError(f"scale: expected {self.n} lengths > 0, got {w.tolist()}")
        self._scale = w.copy()
        self._centres0 = C.copy()
        self._centres = C.copy()
        N = C.shape[0]
        self._sigma_given = sigma is not None
        self._explored: deque | None = None  # samples kept while exploring
        if sigma is None:
            sigma = _spacing(C, w) if N > 1 else 1.0
        self.sigma = check.scalar("sigma", sigma, strict=True)
        self.rate = check.scalar("rate", rate, strict=True)
        self.combined = bool(combined)
        self.instant_weight = check.scalar("instant_weight", instant_weight, strict=True)
        if solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")
        self.solver = solver
        # (not `self.forget`: that is Estimator.forget(rows), which Fusion calls)
        self.forgetting = check.scalar("forget", forget, strict=True)
        if self.forgetting > 1.0:
            raise ValueError(f"forget: expected 0 < forget <= 1, got {self.forgetting:g}")
        self.ridge = check.scalar("ridge", ridge, strict=True)
        self.cutoff = check.scalar("cutoff", cutoff, strict=True)
        self.placement_rate = check.scalar("placement_rate", placement_rate)
        self.min_step = None if min_step is None else check.scalar("min_step", min_step)
        A0 = np.zeros((self.m, self.n)) if A0 is None else check.matrix("A0", A0, (self.m, self.n))
        self._A0 = A0.copy()
        self._units = np.repeat(A0[None], N, axis=0)
        # Each unit's share of every sample seen, the sufficient statistics of Wˡ.
        self._M = np.zeros((N, self.n, self.n))
        self._B = np.zeros((N, self.m, self.n))
        self._mean_uu = np.zeros(())
        self._x = self._centres[0].copy()

    # ------------------------------------------------------------------ public
    @property
    def centres(self) -> np.ndarray:
        return readonly(self._centres)

    @property
    def units(self) -> np.ndarray:
        """The local Jacobians Âˡ, shape (N, m, n)."""
        return readonly(self._units)

    def winner(self, x) -> int:
        """Index of the unit nearest to x."""
        x = check.vector("x", x, self.n)
        return int(np.argmin((((self._centres - x) / self._scale) ** 2).sum(1)))

    @property
    def jacobian(self) -> np.ndarray:
        """Â of the unit nearest to the last observed configuration."""
        return self.jacobian_at(self._x)

    def report(self, x=None) -> dict[str, Any]:
        return {
            "units": {
                "centres": self.centres.tolist(),
                "jacobians": self.units.tolist(),
                "winner": None if x is None else int(self.winner(x)),
            }
        }

    def jacobian_at(self, x) -> np.ndarray:
        return readonly(self._units[self.winner(x)])

    # ------------------------------------------------------------- exploration
    @property
    def exploring(self) -> int | None:
        """Samples kept by the exploration under way, or None when there is none."""
        return None if self._explored is None else len(self._explored)

    def begin_exploration(self) -> None:
        """Keep every sample from now on (and learn from it as ever), for :meth:`place`."""
        self._explored = deque(maxlen=self.EXPLORE_CAPACITY)

    def place(self, shape=None, epochs: int = 20, seed: int = 0) -> dict[str, Any]:
        """End the exploration: units on the visited poses, refitted from its samples.

        Kohonen's map (:func:`kohonen_centres`) over the samples' midpoints x̄_j, in units
        of ``scale``, places a lattice of ``shape`` units (default: as many as now, as a
        1-D lattice unless they are a full grid), ending as k-means; σ, unless it was
        given, becomes half the median distance between nearest new centres.  Every
        unit's statistics are rebuilt from the kept samples with its new neighbourhood,
        and it is set to the
        minimiser of its Wˡ, with the ridge towards the Â the network held at its new
        centre.  ValueError when no exploration is under way or it kept no sample.
        """
        if self._explored is None:
            raise ValueError("explore: no exploration under way (begin one first)")
        if not self._explored:
            raise ValueError("explore: the exploration kept no sample (did the robot move?)")
        kept = list(self._explored)
        X = np.array([k[0] for k in kept])
        N = self._centres.shape[0]
        if shape is None:
            side = round(N ** (1.0 / self.n))
            shape = (side,) * self.n if side**self.n == N else (N,)
        shape = tuple(check.dimension("shape", int(v)) for v in np.atleast_1d(shape)[:8])
        if int(np.prod(shape)) > self.MAX_UNITS:
            raise ValueError(f"shape: {int(np.prod(shape))} units, more than {self.MAX_UNITS}")
        C = kohonen_centres(X / self._scale, shape, epochs=epochs, seed=seed, final_width=0.1)
        C = C * self._scale
        starts = np.array([self.jacobian_at(c) for c in C])
        N = C.shape[0]
        self._centres0, self._centres = C.copy(), C.copy()
        if not self._sigma_given and N > 1:
            # Half the spacing: a unit is fitted to its own pose's observations, which the
            # probes excite in every direction, more than to its neighbours'.
            self.sigma = 0.5 * _spacing(C, self._scale)
        self._units = starts
        self._M = np.zeros((N, self.n, self.n))
        self._B = np.zeros((N, self.m, self.n))
        self._mean_uu = np.array(float(np.mean([k[1] @ k[1] for k in kept])))
        self._explored = None
        reached = 0
        with np.errstate(over="ignore", invalid="ignore"):
            for x_mid, u, delta in kept:
                reached += self._accumulate(x_mid, u, delta).size > 0
            # each unit at the minimiser of its Wˡ over every kept sample, whatever the
            # solver (one pass of gradient steps would leave it near its start):
            # Âˡ = (Bˡ + ρ Sˡ)(Mˡ + ρI)⁻¹, with the ridge towards its start Sˡ
            self._units = self._ridge_minimiser(self._M, self._B, starts)
        if not all(np.isfinite(a).all() for a in (self._M, self._B, self._units)):
            raise ValueError("explore: the kept samples overflow the units' statistics")
        return {
            "units": N,
            "shape": list(shape),
            "samples": len(kept),
            "reached": reached,
            "sigma": self.sigma,
        }

    def observe(self, u, y, x=None, rows=None, noise=None) -> Update:
        if rows is not None:
            raise ValueError("rows: Distributed learns from whole feature vectors; pass rows=None")
        return super().observe(u, y, x, rows, noise)

    # -------------------------------------------------------------------- step
    def _update(self, u, y, r, x, noise) -> Update:
        U, delta = self._secant(u, y, r)
        u = U[0]
        self._x = x
        uu = float(u @ u)
        if uu <= step_floor(self.min_step, self._mean_uu):
            # Carried into the next motion; but no motion at all carries nothing: what
            # changed while the robot stood still was not its doing (a beam settling
            # after a sharp move), and the next secant starts from the newest y.
            self._consume(r, y, U, np.full(r.size, uu == 0.0))
            self._counters.bump("skipped")
            return Update("skipped", r)
        self._consume(r, y, U, True)
        # The secant δ/u best approximates the Jacobian at the midpoint of the motion.
        x_mid = x - 0.5 * u
        if self._explored is not None and np.isfinite(delta).all():
            self._explored.append((x_mid.copy(), u.copy(), delta.copy()))
        win = self.winner(x_mid)
        e = delta - self._units[win] @ u
        saved = [a.copy() for a in (self._M, self._B, self._units, self._centres, self._mean_uu)]
        with np.errstate(over="ignore", invalid="ignore"):
            live = self._accumulate(x_mid, u, delta)
            if self.combined and win not in live:
                live = np.append(live, win)
            self._fit(live, win if self.combined else None, u, delta)
            if self.placement_rate > 0.0:
                # Kohonen: x̄ʷ ← x̄ʷ + ε (x − x̄ʷ)
                self._centres[win] += self.placement_rate * (x_mid - self._centres[win])
        if not all(np.isfinite(a).all() for a in (self._M, self._B, self._units, self._centres)):
            # Overflow on absurd inputs: the sample is dropped, the network kept intact.
            self._M, self._B, self._units, self._centres, self._mean_uu = saved
            self._counters.bump("rejected")
            return Update("rejected", r, innovation=e)
        if live.size == 0 and not self.combined:
            # Beyond every unit's reach: nothing learned, and said so (not an update).
            self._counters.bump("unreached")
            return Update("unreached", r, innovation=e)
        self._counters.bump("updates")
        return Update("updated", r, innovation=e)

    def _accumulate(self, x_mid, u, delta) -> np.ndarray:
        """Add one sample to every unit's statistics; returns the units it reached."""
        d2 = (((self._centres - x_mid) / self._scale) ** 2).sum(-1)
        # hˡ = exp(−‖(x̄ˡ − x)/w‖² / 2σ²), truncated beyond ``cutoff`` σ
        h = np.exp(-d2 / (2.0 * self.sigma * self.sigma))
        h[d2 > (self.cutoff * self.sigma) ** 2] = 0.0
        live = np.flatnonzero(h)
        if live.size == 0:
            return live
        h = h[live]
        # A unit forgets only as fast as new data reaches it: λˡ = 1 − (1 − λ) hˡ
        lam = 1.0 - (1.0 - self.forgetting) * h
        # Mˡ ← λˡ Mˡ + hˡ u uᵀ,   Bˡ ← λˡ Bˡ + hˡ δ uᵀ
        self._M[live] = lam[:, None, None] * self._M[live] + h[:, None, None] * np.outer(u, u)
        self._B[live] = lam[:, None, None] * self._B[live] + h[:, None, None] * np.outer(delta, u)
        self._mean_uu += (float(u @ u) - self._mean_uu) / min(
            self._counters.values["updates"] + 1, 1000
        )
        return live

    def _fit(self, live: np.ndarray, win: int | None, u: np.ndarray, delta: np.ndarray) -> None:
        """Minimise Wˡ for every unit in ``live``, and Hʷ = V + Wʷ for ``win`` (if any).

        The costs are quadratic in Âˡ with the statistics (Mˡ, Bˡ); H adds the newest
        sample once more, weighted by γ_V/γ: (Mʷ + γ_V/γ u uᵀ, Bʷ + γ_V/γ δ uᵀ).
        """
        if live.size == 0:
            return
        M, B, A = self._M[live], self._B[live], self._units[live]
        if win is not None:
            k = int(np.flatnonzero(live == win)[0])
            M, B = M.copy(), B.copy()
            M[k] += self.instant_weight * np.outer(u, u)
            B[k] += self.instant_weight * np.outer(delta, u)
        if self.solver == "gradient":
            # ∂Wˡ/∂Âˡ = Σ_j hˡʲ (Âˡ u_j − δ_j) u_jᵀ = Âˡ Mˡ − Bˡ   (for H, M and B as above)
            grad = A @ M - B
            # The curvature of Wˡ is at most tr Mˡ: a normalised step converges for rate < 2.
            tr = np.trace(M, axis1=1, axis2=2)[:, None, None]
            self._units[live] = A - (self.rate / tr) * grad
        else:
            self._units[live] = self._ridge_minimiser(M, B, self._A0)

    def _ridge_minimiser(self, M: np.ndarray, B: np.ndarray, towards) -> np.ndarray:
        """argmin Wˡ + ρ/2 ‖Âˡ − Tˡ‖² for statistics M (k, n, n), B (k, m, n):
        Âˡ = (Bˡ + ρ Tˡ)(Mˡ + ρI)⁻¹, ρ = ``ridge`` × the mean uᵀu."""
        rho = self.ridge * float(self._mean_uu)
        Mr = M + rho * np.eye(self.n)
        Br = B + rho * towards
        return np.linalg.solve(Mr, Br.transpose(0, 2, 1)).transpose(0, 2, 1)

    _ARRAYS = (*Estimator._ARRAYS, "_centres", "_units", "_M", "_B", "_mean_uu", "_x")

    def _config(self) -> dict[str, Any]:
        return {
            "centres": self._centres0.tolist(),
            "m": self.m,
            "sigma": self.sigma,
            "scale": self._scale.tolist(),
            "rate": self.rate,
            "A0": self._A0.tolist(),
            "combined": self.combined,
            "instant_weight": self.instant_weight,
            "solver": self.solver,
            "forget": self.forgetting,
            "ridge": self.ridge,
            "cutoff": self.cutoff,
            "placement_rate": self.placement_rate,
            "min_step": self.min_step,
        }

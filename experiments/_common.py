"""What every experiment shares: seeds, statistics, convergence, figures and results.

The method, one rule each (docs/results.md states them too):

- **Seeds.** Anything tuned is tuned on :data:`TUNE_SEEDS` and reported on
  :data:`REPORT_SEEDS`, never the same ones.  Spreads are medians with the interquartile
  range over the report seeds (20 of them; ``--quick`` runs 3, a smoke run).
- **Convergence** is :func:`settled`: the *true* error (the simulator's noise-free
  features, not the sensor's) stays within the bound for :data:`HOLD` consecutive steps.
  Each experiment states its bound and the noise floor it sits above.
- **Numbers.** Every number a claim reports is a :class:`Number` with the bound it must
  lie in (a sanity bound, checked by ``--quick`` in CI); the verdict comes from the
  claim's own criteria, each a sentence with the numbers in it.  Nothing on the results
  page is typed by hand: :mod:`experiments.page` renders it from the JSON.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: Seeds anything tuned is tuned on; the report seeds never overlap them.
TUNE_SEEDS = tuple(range(0, 5))
REPORT_SEEDS = tuple(range(100, 120))
#: ``--quick``: enough to produce every figure and number, not to rank anything.
QUICK_TUNE_SEEDS = (0,)
QUICK_REPORT_SEEDS = (100, 101)
#: Consecutive steps the true error must stay within its bound (convergence).
HOLD = 5

VERDICTS = ("holds", "partly", "does not")


@dataclass
class Number:
    """One reported number: its value, unit, what it is, and the range it must lie in
    (``bound``, inclusive; ``None`` on a side means unbounded)."""

    value: float | None
    unit: str
    what: str
    bound: tuple[float | None, float | None] = (None, None)

    def ok(self) -> bool:
        v = self.value
        if v is None or not np.isfinite(v):
            return False
        lo, hi = self.bound
        return (lo is None or v >= lo) and (hi is None or v <= hi)


@dataclass
class Result:
    """What one claim's run found."""

    number: int
    slug: str
    claim: str
    scene: str
    method: str  # how it was measured: the setup, the seeds, the bound and floor
    criteria: list[tuple[str, bool]]  # each criterion, a sentence with its numbers
    numbers: dict[str, Number]
    figure: str  # file name, beside the JSON
    why: str = ""  # what a verdict short of "holds" comes from
    seconds: float = 0.0
    quick: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        met = [ok for _, ok in self.criteria]
        if all(met):
            return "holds"
        return "partly" if any(met) else "does not"

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["verdict"] = self.verdict
        d["numbers"] = {k: asdict(v) for k, v in self.numbers.items()}
        d["criteria"] = [{"text": t, "met": bool(ok)} for t, ok in self.criteria]
        return d


# ------------------------------------------------------------------ statistics
def spread(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """Median and interquartile range of the finite values; ``missing`` counts the rest
    (a run that never converged, say)."""
    values = list(values)
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    total = len(values)
    if v.size == 0:
        return {"median": None, "q1": None, "q3": None, "n": 0, "missing": total}
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "n": int(v.size),
        "missing": int(total - v.size),
    }


def band(curves: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q1, median, q3) per step of equal-length curves, one per seed."""
    C = np.asarray(curves, dtype=float)
    q1, med, q3 = np.nanpercentile(C, [25, 50, 75], axis=0)
    return q1, med, q3


def settled(errors: Sequence[float], bound: float, hold: int = HOLD) -> int | None:
    """The first step from which the true error stays ≤ ``bound`` for ``hold``
    consecutive steps; None if it never does."""
    e = np.asarray(errors, dtype=float)
    run = 0
    for k, v in enumerate(e):
        run = run + 1 if v <= bound else 0
        if run >= hold:
            return k - hold + 1
    return None


#: An error counts as recovered within this factor of its level before a change.
RECOVERED = 1.5


def recovery(errors: Sequence[float], at: int, level: float) -> int | None:
    """Steps after ``at`` until the error (a 5-step running median) is back within
    :data:`RECOVERED` × ``level``, its own level before the change; None if it never is.
    (Halfway back from each run's own jump would favour the run that jumped highest, or
    whose first update already undid most of it.)"""
    e = np.asarray(errors, dtype=float)
    smooth = np.array([np.median(e[k : k + 5]) for k in range(at, len(e) - 4)])
    back = np.flatnonzero(smooth <= RECOVERED * level)
    return int(back[0]) if back.size else None


def relative_error(A, T, scale=None) -> float:
    """‖Â − A‖ / ‖A‖ (Frobenius), rows first divided by ``scale`` (features in their
    error scale weigh alike)."""
    A, T = np.asarray(A, dtype=float), np.asarray(T, dtype=float)
    if scale is not None:
        s = np.asarray(scale, dtype=float)[:, None]
        A, T = A / s, T / s
    return float(np.linalg.norm(A - T) / np.linalg.norm(T))


# -------------------------------------------------------------------- running
class Context:
    """What a claim's ``run`` is given: the mode, its seeds, where to write, progress."""

    def __init__(self, out: Path, quick: bool, workers: int):
        self.out = out
        self.quick = quick
        self.workers = workers
        self.tune_seeds = QUICK_TUNE_SEEDS if quick else TUNE_SEEDS
        self.report_seeds = QUICK_REPORT_SEEDS if quick else REPORT_SEEDS
        self.label = ""

    def pick(self, full, quick):
        """``full`` normally, ``quick`` under ``--quick``."""
        return quick if self.quick else full

    def progress(self, msg: str) -> None:
        print(f"  [{self.label}] {msg}", file=sys.stderr, flush=True)

    def map(self, fn: Callable, jobs: Sequence[tuple], what: str = "runs") -> list:
        """``[fn(*job) for job in jobs]`` over the worker processes, in order, with
        progress every tenth of the way."""
        t0 = time.monotonic()
        step = max(1, len(jobs) // 10)
        with contextlib.ExitStack() as stack:
            if self.workers <= 1 or len(jobs) == 1:
                outcomes = (fn(*job) for job in jobs)
            else:
                pool = stack.enter_context(ProcessPoolExecutor(self.workers))
                outcomes = (f.result() for f in [pool.submit(fn, *job) for job in jobs])
            results = []
            for i, out in enumerate(outcomes, 1):
                results.append(out)
                if i % step == 0 or i == len(jobs):
                    self.progress(f"{what}: {i}/{len(jobs)} ({time.monotonic() - t0:.0f} s)")
        return results

    def figure_path(self, slug: str) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        return self.out / f"{slug}.png"


def save_figure(fig, path: Path) -> str:
    """Write ``fig`` as PNG at 110 dpi and close it; returns the file name."""
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display), with the house style."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "figure.dpi": 110,
            "font.size": 9,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "legend.fontsize": 8,
            "axes.titlesize": 10,
        }
    )
    return plt


def bars(ax, spreads: dict, labels, fontsize=None) -> None:
    """Medians as bars with their interquartile range, one per key of ``spreads`` (a
    :func:`spread` each), colours in the figure's cycle order."""
    names = list(spreads)
    pos = np.arange(len(names))
    med = [spreads[k]["median"] for k in names]
    err = [
        [spreads[k]["median"] - spreads[k]["q1"] for k in names],
        [spreads[k]["q3"] - spreads[k]["median"] for k in names],
    ]
    ax.bar(pos, med, yerr=err, capsize=4, color=[f"C{i}" for i in range(len(names))])
    ax.set_xticks(pos, labels, fontsize=fontsize)


def case_panel(ax, runs: dict, conv: dict, bound: float, floor, ylabel: str) -> None:
    """A case study's error curves: each variant's median and IQR of the true error per
    step, with the convergence bound and the measured noise floor."""
    for name, rs in runs.items():
        q1, med, q3 = band([r["errors"] for r in rs])
        k = np.arange(len(med))
        c = conv[name]
        ax.semilogy(k, med, label=f"{name}: {c['median'] or 0:.0f} steps, {c['n']} reached")
        ax.fill_between(k, q1, q3, alpha=0.2)
    ax.axhline(bound, color="k", ls="--", lw=1, label=f"bound {bound:g}")
    if floor is not None:
        ax.axhline(floor, color="grey", ls=":", lw=1, label="noise floor (oracle)")
    n = len(next(iter(runs.values())))
    ax.set(xlabel="step (50 ms)", ylabel=ylabel, title=f"{n} reachable targets (median, IQR)")
    ax.legend(fontsize=7)


def write_result(out: Path, result: Result) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{result.slug}.json"
    path.write_text(json.dumps(result.to_json(), indent=1, default=_plain) + "\n")
    return path


def _plain(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON: {type(o).__name__}")

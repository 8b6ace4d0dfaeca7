"""experiments/: the helpers against exact answers, and the ``--quick`` run end to end
(every figure and number produced and within its bound, the page rendered from them)."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import __main__ as runner
from experiments._common import Number, Result, relative_error, settled, spread
from experiments._maps import PlanarMap
from tests.harness import python

ROOT = Path(__file__).resolve().parents[2]


def test_settled_needs_the_bound_held_for_five_steps():
    e = [5, 0.5, 0.5, 0.5, 0.5, 2, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    assert settled(e, 1.0) == 6  # the first run of four is broken by the 2
    assert settled(e, 1.0, hold=4) == 1
    assert settled([2, 2, 2], 1.0) is None


def test_spread_is_median_and_quartiles_and_counts_the_missing():
    s = spread([1.0, 2.0, 3.0, 4.0, 5.0, None, float("nan")])
    assert (s["median"], s["q1"], s["q3"], s["n"], s["missing"]) == (3.0, 2.0, 4.0, 5, 2)
    assert spread([None, None])["median"] is None


def test_relative_error_weighs_scaled_rows_alike():
    T = np.array([[100.0, 0.0], [0.0, 1.0]])
    A = T + np.array([[10.0, 0.0], [0.0, 0.0]])
    assert relative_error(A, T) == pytest.approx(10.0 / np.hypot(100.0, 1.0))
    # in scaled units (100, 1) both rows are 1 and the error 0.1 of one of them
    assert relative_error(A, T, scale=[100.0, 1.0]) == pytest.approx(0.1 / np.sqrt(2.0))


def test_a_verdict_comes_from_its_criteria():
    def result(*met):
        return Result(0, "x", "c", "s", "m", [(f"c{i}", ok) for i, ok in enumerate(met)], {}, "f")

    assert result(True, True).verdict == "holds"
    assert result(True, False).verdict == "partly"
    assert result(False, False).verdict == "does not"
    assert Number(0.5, "", "", (0, 1)).ok() and not Number(1.5, "", "", (0, 1)).ok()
    assert not Number(None, "", "").ok() and not Number(float("nan"), "", "").ok()


def test_the_planar_map_is_the_scene_tracker_geometry():
    pm = PlanarMap(2)
    # the scene's own features (the tracker's model) at home
    np.testing.assert_allclose(pm.features(pm.home), pm.scene.features(points=2), atol=1e-9)
    # its Jacobian against the sim's through the position interface: one control period
    # of the joint servos, which reach ~98% of a commanded step in it (2.4% apart)
    tip = PlanarMap(1)
    assert relative_error(tip.jacobian(tip.home), tip.scene.ground_truth_jacobian()) < 0.04
    A = pm.jacobian(pm.home)
    assert A.shape == (4, 2) and np.allclose(A[:2], tip.jacobian(tip.home))
    # more points than the scene tracks: the tip and elbow first, then along the links
    assert PlanarMap(6).m == 12
    np.testing.assert_allclose(PlanarMap(6).features(pm.home)[:4], pm.features(pm.home))
    with pytest.raises(ValueError, match="points"):
        PlanarMap(11)
    # its exact Jacobian is central differences' (to their ~1e-8), the image rolled too
    rng, h = np.random.default_rng(0), 1e-6
    for points, rotate in ((1, 0.0), (2, 0.35), (6, -1.2)):
        pm = PlanarMap(points)
        pm.rotate = rotate
        for _ in range(4):
            q = pm.home + rng.uniform(-0.5, 0.5, 2)
            fd = [(pm.features(q + h * e) - pm.features(q - h * e)) / (2 * h) for e in np.eye(2)]
            np.testing.assert_allclose(pm.jacobian(q), np.array(fd).T, rtol=0, atol=1e-5)


#: Every claim's number, in the runner's order: the quick run is one test a claim, so
#: that the claims spread over the test workers (run as one, it was the suite's tail).
NUMBERS = [importlib.import_module(f"experiments.{name}").NUMBER for name in runner.CLAIMS]


def test_the_quick_run_covers_every_claim():
    assert NUMBERS == list(range(1, 11))


@pytest.mark.slow("minutes")  # (run first: a long test taken last is a tail)
@pytest.mark.parametrize("number", NUMBERS)
def test_the_quick_run_produces_every_figure_and_number(tmp_path, number):
    """The CI run, a claim at a time: its PNG and JSON, every number within its stated
    bound, and the page listing it.  The claims whose answer is exact (the laws' and the
    secant condition's) must hold even on 2 seeds."""
    out = tmp_path / "quick"
    args = ["--quick", "--check", "--only", str(number), "--workers", "1", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "experiments", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert runner.check(out, [number]) == []
    (path,) = out.glob("*.json")
    d = json.loads(path.read_text())
    assert d["number"] == number
    assert d["quick"] is True and d["seconds"] > 0
    if number in (2, 3):
        assert d["verdict"] == "holds"
    if number == 1:
        assert d["criteria"][0]["met"]  # inside the box, the law reaches its target
    page = (out / "results.md").read_text()
    assert f"]({d['figure']})" in page or f"(./{d['figure']})" in page
    assert f"## {d['number']}. " in page


def test_the_results_page_is_what_the_json_says():
    proc = python("-m", "experiments.page", "--check")
    assert proc.returncode == 0, proc.stderr

"""Closed loops on the MuJoCo scenes, measured by their true (noise-free) error.

The loop is the library's own :class:`~sensorimotor.logic.loop.Loop` (the services'
pieces in lockstep); these helpers add what an experiment needs around it: reachable
targets, the true error after every step, and the true Jacobian where asked.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sensorimotor.logic.loop import Loop
from sensorimotor.scenes import make_scene, scene_class
from sensorimotor.sensors import SensorSpec


def true_features(scene) -> np.ndarray:
    """The scene's features from its true geometry now (no sensor, no noise)."""
    mujoco.mj_forward(scene.model, scene.data)
    return scene.features()


def true_error(scene, target, scale) -> float:
    """‖(y − y*) / s‖: the true feature error in the scene's error scale s."""
    return float(np.linalg.norm((true_features(scene) - target) / scale))


def drive(scene, x_goal, steps: int = 400) -> None:
    """Command the scene towards pose ``x_goal`` (each step at most ``max_step``), then
    hold until it settles."""
    for _ in range(steps):
        u = x_goal - scene.x_target
        if np.all(np.abs(u) < 1e-12):
            break
        scene.command(u)
        scene.step()
    for _ in range(40):
        scene.step()


def reachable_target(scene_name: str, rng, fraction: float = 0.6):
    """(y*, x*): the true features at a random pose within ``fraction`` of the workspace
    box about home, reached through the position interface (so y* is reachable)."""
    sc = make_scene(scene_name)
    lo, hi = sc.workspace_bounds()
    home = sc.x_target.copy()
    goal = np.clip(home + fraction * 0.5 * (hi - lo) * rng.uniform(-1, 1, home.size), lo, hi)
    drive(sc, goal)
    return true_features(sc), sc.x_target.copy()


def seeded(sensors: list, seed: int) -> list:
    """Sensor kinds as full specifications, each noise seeded from the run's ``seed`` and
    its place (a (kind, spec, options) given whole is kept)."""
    return [
        s if not isinstance(s, str) else (s, SensorSpec(seed=1000 * seed + i), {})
        for i, s in enumerate(sensors)
    ]


def loop_errors(
    scene_name: str,
    sensors: list,
    method: str,
    target,
    steps: int,
    seed: int,
    A0=None,
    params=None,
    servo=None,
    every=None,
):
    """Run a :class:`Loop` to ``target`` for ``steps`` steps; the true scaled error after
    each step (and at the start, index 0).  ``every(loop, k)`` is called after step k."""
    cls = scene_class(scene_name)
    scale = np.asarray(cls.feature_set().scale, dtype=float)
    target = np.asarray(target, dtype=float)
    with Loop(
        scene_name, seeded(sensors, seed), method=method, params=params, A0=A0, servo=servo or {}
    ) as L:
        L.servo.set_target(target)
        errors = [true_error(L.scene, target, scale)]
        for k in range(steps):
            L.step()
            errors.append(true_error(L.scene, target, scale))
            if every is not None:
                every(L, k)
        return np.array(errors), L


def explore_step(L: Loop, u) -> dict[str, float]:
    """One lockstep step of ``L`` with the motion ``u`` given (an exploration), instead
    of the servo's: the sensors measure, the estimator learns, the robot moves.  Returns
    the features measured, by name."""
    from sensorimotor.logic.loop import world_state

    sc = L.scene
    L.seq += 1
    world = world_state(sc, L.seq)
    L.fusion.on_state(sc.time, L.seq, sc.x_target.copy())
    measured = {}
    for s in L.sensors:
        r = s.sample(world)
        if r is not None:
            fs = s.features(r)
            L.fusion.on_features(fs)
            if fs.y is not None:
                measured.update(zip(fs.names, fs.y.tolist(), strict=True))
    sc.command(u)
    sc.step()
    return measured


def case_run(
    scene_name: str,
    sensors: list,
    method: str,
    seed: int,
    steps: int,
    gain: float,
    A0=None,
    keep_backbone: bool = False,
    truth=None,
) -> dict:
    """One closed-loop run of a case study to a reachable target: the true scaled error
    per step, (``keep_backbone``, the beam) the backbone at every step, and
    ``truth(loop)`` at the end (a module-level function: the runs are pickled)."""
    rng = np.random.default_rng(seed)
    target, x_goal = reachable_target(scene_name, rng)
    shapes, target_backbone = [], None
    if keep_backbone:  # the beam at the target: the reached pose, driven to again
        sc = make_scene(scene_name)
        drive(sc, x_goal)
        target_backbone = sc.backbone().tolist()

    def every(L, k):
        if keep_backbone:
            shapes.append(L.scene.backbone().tolist())

    e, L = loop_errors(
        scene_name,
        sensors,
        method,
        target,
        steps,
        seed,
        A0=A0,
        servo={"gain": gain},
        every=every,
    )
    out = {
        "seed": seed,
        "method": method,
        "gain": gain,
        "errors": e.tolist(),
        "target": target.tolist(),
        "counts": dict(L.servo.counts),
        "report": {
            k: v
            for k, v in L.fusion.report().items()
            if k in ("parameters", "physical", "updates", "counters")
        },
        "x": L.scene.x_target.tolist(),
    }
    if truth is not None:
        out["truth"] = truth(L)
    if keep_backbone:
        out["backbones"] = shapes
        out["target_backbone"] = target_backbone
    return out


def against_oracle(
    ctx,
    scene_name: str,
    sensors: list,
    method: str,
    label: str,
    bound: float,
    steps: int,
    tune_steps: int,
    gains,
    gain: float,
    keep_backbone: bool = False,
    truth=None,
):
    """A case study's runs: ``method`` from Â = 0 at ``gain``, the oracle at the same gain,
    and the oracle at its best of ``gains`` (tuned on the tuning seeds by the mean steps to
    converge within ``bound``, a run that never does counting ``tune_steps``).  Returns
    (the oracle's best gain, {variant name: runs}), the estimated method's first."""
    from experiments._common import settled

    jobs = [
        (scene_name, sensors, "oracle", s, tune_steps, g) for g in gains for s in ctx.tune_seeds
    ]
    tuned = ctx.map(case_run, jobs, "tuning the oracle's gain")

    def mean_steps(g):
        st = [settled(r["errors"], bound) for r in tuned if r["gain"] == g]
        return np.mean([tune_steps if s is None else s for s in st])

    best = min(gains, key=mean_steps)
    variants = {
        label: (method, gain, "zeros", keep_backbone, truth),
        f"oracle, λ = {gain:g}": ("oracle", gain, None, False, None),
        f"oracle, its best λ = {best:g}": ("oracle", best, None, False, None),
    }
    runs = {}
    for name, (m, g, A0, keep, tr) in variants.items():
        jobs = [(scene_name, sensors, m, s, steps, g, A0, keep, tr) for s in ctx.report_seeds]
        runs[name] = ctx.map(case_run, jobs, name)
    return best, runs

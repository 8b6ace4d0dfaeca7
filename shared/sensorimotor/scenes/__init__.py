"""The scenes, by name: the paper's two case studies and a small planar arm.

This registry is the only place a scene's name is looked up.  Every other module takes a
scene's facts from its class (see :mod:`sensorimotor.scenes.base`)::

    cls = scene_class("beam")          # the facts, no physics loaded
    cls.feature_set().names            # ('kappa', 'theta')
    scene = make_scene("beam")         # the physics too

A new scene is one module beside its MJCF, and one line here.
"""

from __future__ import annotations

from sensorimotor import defaults
from sensorimotor.scenes.base import (
    CommandReport,
    EstimatorPriors,
    FeatureSet,
    Scene,
    SensorSetup,
)
from sensorimotor.scenes.beam import BeamScene
from sensorimotor.scenes.planar import PlanarScene
from sensorimotor.scenes.ultrasound import UltrasoundScene

SCENES: dict[str, type[Scene]] = {
    cls.name: cls for cls in (BeamScene, UltrasoundScene, PlanarScene)
}

#: The scene a service runs when none is named: the paper's first case study.
DEFAULT = BeamScene.name


def scene_class(name: str) -> type[Scene]:
    """The class of scene ``name``: its facts, without loading its physics; ValueError
    naming the scene otherwise."""
    if not isinstance(name, str) or name not in SCENES:
        raise ValueError(f"scene: expected one of {sorted(SCENES)}, got {name!r}")
    return SCENES[name]


def make_scene(
    name: str,
    params: dict[str, float] | None = None,
    control_period: float = defaults.SIM["control_period"],
) -> Scene:
    """A scene by name; ValueError naming the scene or an unknown parameter."""
    return scene_class(name)(params, control_period)


def check_complete(cls: type[Scene]) -> list[str]:
    """What scene class ``cls`` fails to state (empty when it is complete): every
    attribute the other layers read, with consistent shapes."""
    problems = []
    for attr in (
        "name",
        "xml",
        "task_names",
        "arm_joints",
        "max_step",
        "workspace",
        "fd_step",
        "PARAMS",
        "feature_sets",
        "priors",
        "sensors",
        "services",
    ):
        if not hasattr(cls, attr):
            problems.append(f"{attr}: missing")
    if problems:
        return problems
    n = len(cls.task_names)
    for attr in ("max_step", "fd_step"):
        if len(getattr(cls, attr)) != n:
            problems.append(f"{attr}: expected {n} values")
    if any(len(b) != n for b in cls.workspace):
        problems.append(f"workspace: expected two corners of {n} values")
    if not (cls.scene_dir() / cls.xml).is_file():
        problems.append(f"xml: no file {cls.xml} beside the scene's module")
    if not cls.feature_sets:
        problems.append("feature_sets: empty")
    for fs in cls.feature_sets:
        m = fs.m
        if len(fs.units) != m or len(fs.scale) != m or len(fs.target) != m:
            problems.append(f"feature set {fs.names}: units, scale and target need {m} values")
        if len(fs.A0) != m or any(len(row) != n for row in fs.A0):
            problems.append(f"feature set {fs.names}: A0 must be {m}×{n}")
        if any(s <= 0 for s in fs.scale):
            problems.append(f"feature set {fs.names}: scale must be > 0")
    p = cls.priors
    if len(p.P0) != n or len(p.Q) != n or any(len(b) != n for b in p.box):
        problems.append(f"priors: P0, Q and both box corners need {n} values")
    if not cls.sensors:
        problems.append("sensors: the scene has none")
    for kind, make in cls.sensors.items():
        setup = make()
        try:
            cls.feature_set(setup.features)
        except ValueError:
            problems.append(f"sensors.{kind}: its features {setup.features} are in no feature set")
    for kind in cls.services:
        if kind not in cls.sensors:
            problems.append(f"services: {kind} is not one of the scene's sensors")
    covered = {f for k in cls.services if k in cls.sensors for f in cls.sensors[k]().features}
    if cls.sensors and not set(cls.feature_set().names) <= covered:
        problems.append("services: the sensors started do not measure every default feature")
    return problems


__all__ = [
    "DEFAULT",
    "SCENES",
    "BeamScene",
    "CommandReport",
    "EstimatorPriors",
    "FeatureSet",
    "PlanarScene",
    "Scene",
    "SensorSetup",
    "UltrasoundScene",
    "check_complete",
    "make_scene",
    "scene_class",
]

"""The layout keeps its promises: every scene states every fact, a scene's name is looked
up only in the registry, and the pure layers never import zenoh."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from sensorimotor.scenes import SCENES, check_complete, scene_class
from sensorimotor.transport.local import ROOT

SHARED = ROOT / "shared" / "sensorimotor"
#: The layers that never import zenoh: algorithms, the world, the logic, the wire.
PURE = [
    "estimation",
    "perception",
    "scenes",
    "sensors",
    "logic",
    "control.py",
    "maths.py",
    "messages.py",
    "keys.py",
    "config.py",
    "defaults.py",
    "arrays.py",
    "recording",
    "problems.py",
]


def _sources(*roots: Path):
    for root in roots:
        yield from ([root] if root.suffix == ".py" else sorted(root.rglob("*.py")))


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_registered_scene_is_complete(name):
    assert check_complete(SCENES[name]) == []


def test_an_incomplete_scene_is_named_for_what_it_lacks():
    class Half(SCENES["planar"]):
        name = "half"
        services = ("camera",)  # not one of its sensors

    assert "services: camera is not one of the scene's sensors" in check_complete(Half)


def test_a_scenes_name_is_looked_up_only_in_the_registry():
    """No comparison with a scene's name, and no table keyed by one, outside scenes/."""
    names = set(SCENES)
    found = []
    for path in _sources(SHARED, ROOT / "services"):
        if SHARED / "scenes" in path.parents:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            constants = []
            if isinstance(node, ast.Compare):
                constants = [node.left, *node.comparators]
                for c in node.comparators:  # `scene in ("beam", ...)`
                    if isinstance(c, ast.Tuple | ast.List | ast.Set):
                        constants += c.elts
            elif isinstance(node, ast.Dict):
                constants = [k for k in node.keys if k is not None]
            elif isinstance(node, ast.Subscript):
                constants = [node.slice]
            for c in constants:
                if isinstance(c, ast.Constant) and c.value in names:
                    found.append(f"{path.relative_to(ROOT)}:{c.lineno}: {c.value!r}")
    assert found == []


def test_the_pure_layers_never_import_zenoh():
    found = []
    for path in _sources(*(SHARED / p for p in PURE)):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module]
            found += [
                f"{path.relative_to(ROOT)}: {m}"
                for m in mods
                if m.split(".")[0] in ("zenoh", "services")
            ]
    assert found == []


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_sensor_a_scene_names_has_a_service(name):
    for kind in scene_class(name).sensors:
        assert (ROOT / "services" / kind / "main.py").is_file(), kind


def test_the_wheel_carries_the_services_and_every_scenes_model(tmp_path):
    """`sensorimotor up` from an installed package needs services/ and the MJCF files."""
    import subprocess
    import sys
    import zipfile

    out = subprocess.run(
        [
            *(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"),
            *("-q", "-w", str(tmp_path), str(ROOT)),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    (wheel,) = tmp_path.glob("sensorimotor-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for svc in ("router", "sim", "sensor", "camera", "tracker", "estimator", "controller"):
        assert f"services/{svc}/main.py" in names, svc
    for cls in SCENES.values():
        assert f"sensorimotor/scenes/{cls.xml}" in names, cls.xml


def test_no_secret_goes_into_a_build_context():
    """make-secrets.sh writes keys and passwords into deploy/secure/secrets by default;
    every image is built from the checkout, so .dockerignore must keep them out."""
    ignored = {
        line.strip()
        for line in (ROOT / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {"deploy/secure/secrets", "**/*.key", "**/*.pem", "**/users.txt"} <= ignored

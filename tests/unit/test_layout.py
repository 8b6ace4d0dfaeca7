"""The layout keeps its promises: every scene states every fact, a scene's name is looked
up only in the registry, and the pure layers never import zenoh."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from sensorimotor.scenes import SCENES, check_complete, scene_class
from tests.harness import ROOT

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
    assert {"services/cli/app.py", "services/cli/__main__.py"} <= names  # (the command)
    (entry,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    assert "sensorimotor = services.cli.app:main" in zipfile.ZipFile(wheel).read(entry).decode()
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


def _import_graph() -> dict[str, set[str]]:
    """module → the modules of this repository it imports (sensorimotor.*, services.*),
    wherever in it the import is (a function's own import counts: it is the same edge
    when the function runs)."""
    files = {}
    for base, top in ((ROOT / "shared", "sensorimotor"), (ROOT, "services")):
        for path in (base / top).rglob("*.py"):
            parts = path.relative_to(base).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in files.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    edges.add(full if full in files else node.module)
            elif isinstance(node, ast.Import):
                edges.update(alias.name for alias in node.names)
            elif (  # importlib.import_module(f"services.{name}.main"): an import too
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
                and node.args
            ):
                arg = node.args[0]
                head = arg.values[0] if isinstance(arg, ast.JoinedStr) and arg.values else arg
                if isinstance(head, ast.Constant) and isinstance(head.value, str):
                    edges.add(head.value.split(".")[0])
        graph[name] = {e for e in edges if e in files and e != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_import_graph_has_no_cycle_and_no_upward_import():
    """The layers, bottom up: the library (shared/sensorimotor), the service shells, and
    the command line (services/cli), which may import both; the library imports neither
    (its command line imported three service modules once, and two of its modules each
    other)."""
    graph = _import_graph()
    assert len(graph) > 70 and "sensorimotor.logic.fusion" in graph["services.estimator.main"]
    assert _cycles(graph) == []
    upward = sorted(
        (m, t)
        for m, targets in graph.items()
        for t in targets
        if m.startswith("sensorimotor") and t.startswith("services")
    )
    assert upward == []
    shells = [
        (m, t)
        for m, targets in graph.items()
        for t in targets
        if not m.startswith("services.cli") and t.startswith("services.cli")
    ]
    assert shells == []
    assert {"services.recorder.main", "services.sensor.main"} <= graph["services.cli.app"] | (
        graph["services.cli.recording"]
    )
    # the check finds what it is for: a cycle such as app ↔ recording, once here
    graph["services.cli.bus"].add("services.cli.app")
    assert _cycles(graph) == [["services.cli.app", "services.cli.bus", "services.cli.recording"]]


def test_every_endpoint_names_its_handler_where_it_is_declared():
    """One handler per declaration, bound where it is declared (zenoh-python's examples):
    no declaration under a string tag, and no loop that dispatches on one (each endpoint
    was named twice, once as a tag and once in an ``if tag == ...`` chain)."""
    from sensorimotor.transport.service import Endpoints

    declaring = {"subscribe", "queryable", "liveliness", "get"}
    found = []
    for path in _sources(SHARED / "transport", ROOT / "services"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)}"
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", "") in declaring
                and "ep" in ast.unparse(node.func.value).split(".")
                and len(node.args) > 1
                and isinstance(node.args[1], ast.Constant)
            ):
                found.append(f"{where}: declared under the tag {node.args[1].value!r}")
            elif isinstance(node, ast.FunctionDef | ast.Lambda) and "tag" in {
                a.arg for a in node.args.args
            }:
                found.append(f"{where}: takes a tag to dispatch on")
    assert found == []
    ep = Endpoints(None)  # (refused before the session is touched)
    for declare in (ep.subscribe, ep.queryable, ep.liveliness, ep.get):
        with pytest.raises(TypeError, match="^handler: expected a function of the item"):
            declare("sensorimotor/r/robot/state", "state")


def test_the_controller_and_the_estimator_start_without_mujoco():
    """They read the scenes' facts (names, boxes, priors, feature sets), never their
    physics: MuJoCo is imported at its first use (sensorimotor._lazy), which took their
    start's CPU from 0.47 to 0.37 s (the controller) and 0.46 to 0.39 s (the estimator),
    for every one a stack or a test starts."""
    import importlib

    from sensorimotor._lazy import mujoco
    from tests.harness import python

    code = (
        "import sys, services.controller.main, services.estimator.main; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'mujoco'))"
    )
    out = python("-c", code)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr
    assert mujoco.MjData is importlib.import_module("mujoco").MjData  # (the real one)


def test_one_launcher_starts_every_service_process(monkeypatch):
    """``python -m services.<name>.main`` is built in transport/launch.py alone (up, the
    test stacks and the benches each built their own, with three PYTHONPATHs); it puts
    the checkout first and keeps what was inherited, and names a service, nothing else."""
    import re
    import subprocess

    from sensorimotor.transport import launch

    built = re.compile(r'"-m",\s*f?"services\.')
    others = [
        str(path.relative_to(ROOT))
        for path in _sources(SHARED, ROOT / "services", ROOT / "bench")
        if built.search(path.read_text()) and path.name != "launch.py"
    ]
    assert others == []
    assert launch.CHECKOUT == ROOT
    env = launch.service_env({"PYTHONPATH": "/elsewhere", "PYTHONUNBUFFERED": "0"})
    assert env["PYTHONPATH"].split(":") == [str(ROOT), str(ROOT / "shared"), "/elsewhere"]
    assert env["PYTHONUNBUFFERED"] == "0"  # (what it was given stays)
    with pytest.raises(ValueError, match="^service: expected a service's name"):
        launch.launch("../sim")
    proc = launch.launch("router", ["--help"], stdout=subprocess.PIPE, text=True)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "--listen" in out


def test_the_library_and_the_services_take_nothing_from_the_tests():
    """The test and bench harness (a local stack, fake payloads, floods) lives in
    tests/harness.py; it shipped inside the library once, which used none of it."""
    found = []
    for path in _sources(SHARED, ROOT / "services"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = (
                [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else []
            )
            found += [f"{path.relative_to(ROOT)}: {n}" for n in names if n.split(".")[0] == "tests"]
    assert found == []
    assert not (SHARED / "transport" / "local.py").exists()

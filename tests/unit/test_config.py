"""Settings layering and the key contract."""

import dataclasses

import pytest

from sensorimotor import config
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys


@dataclasses.dataclass
class Demo:
    rate: float = 10.0
    count: int = 3
    verbose: bool = False
    bus: BusSettings = dataclasses.field(default_factory=BusSettings)


def test_defaults_file_environment_and_overrides_layer_in_order(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('rate = 20.0\ncount = 4\n[bus]\nrobot = "filed"\n')
    env = {"SENSORIMOTOR_COUNT": "5", "SENSORIMOTOR_BUS_CONNECT": '["tcp/10.0.0.1:7447"]'}
    s = config.load(Demo, f, {"bus.robot": "cli", "verbose": None}, environ=env)
    assert (s.rate, s.count, s.verbose) == (20.0, 5, False)
    assert s.bus.robot == "cli" and s.bus.connect == ["tcp/10.0.0.1:7447"]
    assert config.load(Demo, environ={}).bus.connect == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize(
    ("toml", "env", "overrides", "match"),
    [
        ("speed = 1\n", {}, {}, "speed: unknown setting .*known: bus, count, rate, verbose"),
        ("[bus]\nrobott = 'x'\n", {}, {}, "bus.robott: unknown setting"),
        ("", {}, {"count": 2.5}, "count: expected an integer"),
        ("", {"SENSORIMOTOR_RATE": "fast"}, {}, "rate: expected a number"),
        ("", {"SENSORIMOTOR_VERBOSE": "maybe"}, {}, "verbose: expected true or false"),
        ("", {}, {"bus.mode": "satellite"}, "bus.mode: expected client, peer or router"),
        ("", {}, {"bus.robot": "a/b"}, "bus.robot: expected a plain name"),
        ("rate = [", {}, {}, "config: .* is not valid TOML"),
        ("bus = 3\n", {}, {}, "bus: expected a table of settings"),
        ("", {}, {"bus.connect": "127.0.0.1:7447"}, "bus.connect: expected a list of endpoints"),
        ("[bus]\nlisten = [7447]\n", {}, {}, "bus.listen: expected a list of endpoints"),
    ],
)
def test_bad_settings_name_the_key(tmp_path, toml, env, overrides, match):
    f = tmp_path / "s.toml"
    f.write_text(toml)
    with pytest.raises(ValueError, match=match):
        config.load(Demo, f, overrides, environ=env)


def test_bus_settings_built_directly_check_their_endpoints():
    # (A bare string once reached Zenoh as a config error, retried for 30 s as if the
    # router were down.)
    assert BusSettings(connect="tcp/10.0.0.1:7447").connect == ["tcp/10.0.0.1:7447"]
    with pytest.raises(ValueError, match="bus.connect: expected a list of endpoints"):
        BusSettings(connect=["localhost"])


def test_missing_config_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="config: no such file"):
        config.load(Demo, tmp_path / "nope.toml", environ={})


def test_keys_follow_the_contract():
    k = Keys("arm1")
    assert k.robot_state == "sensorimotor/arm1/robot/state"
    assert k.features("camera") == "sensorimotor/arm1/sensors/camera/features"
    assert k.all_features == "sensorimotor/arm1/sensors/*/features"
    assert k.alive("sim") == "sensorimotor/arm1/alive/sim"
    assert k.sensor_of("sensorimotor/arm1/sensors/tracker/features") == "tracker"
    with pytest.raises(ValueError, match="sensor: expected a plain name"):
        k.features("a/b")
    with pytest.raises(ValueError, match="robot: expected a plain name"):
        Keys("*")
    with pytest.raises(ValueError, match="not a sensor key of robot 'arm1'"):
        k.sensor_of("sensorimotor/arm2/sensors/x/features")


def test_every_layer_reaches_a_real_services_setting(tmp_path, monkeypatch):
    """defaults (the table) → file → environment → command line, on the controller."""
    from sensorimotor import defaults
    from services.controller.main import parse

    for var in [v for v in __import__("os").environ if v.startswith("SENSORIMOTOR_")]:
        monkeypatch.delenv(var)
    f = tmp_path / "c.toml"
    f.write_text("gain = 0.4\n")
    assert parse([]).gain == defaults.CONTROLLER["gain"]
    assert parse(["--config", str(f)]).gain == 0.4
    monkeypatch.setenv("SENSORIMOTOR_GAIN", "0.5")
    assert parse(["--config", str(f)]).gain == 0.5
    assert parse(["--config", str(f), "--gain", "0.6"]).gain == 0.6
    monkeypatch.setenv("SENSORIMOTOR_SCENE", "planar")
    assert parse([]).scene == "planar"
    monkeypatch.setenv("SENSORIMOTOR_SCENE", "moon")
    with pytest.raises(ValueError, match="scene: expected one of"):
        parse([])


def test_no_saturation_is_one_encoding_in_every_format(tmp_path, monkeypatch):
    from services.controller.main import parse

    for var in [v for v in __import__("os").environ if v.startswith("SENSORIMOTOR_")]:
        monkeypatch.delenv(var)
    f = tmp_path / "c.toml"
    f.write_text('limit = "none"\n')  # TOML has no null
    assert parse(["--config", str(f)]).limit is None
    assert parse(["--limit", "none"]).limit is None
    assert parse(["--limit", "2"]).limit == 2.0
    monkeypatch.setenv("SENSORIMOTOR_LIMIT", "null")
    assert parse([]).limit is None


def test_a_variable_that_names_no_setting_is_named_with_what_it_meant():
    from services.controller.main import Settings as Controller
    from services.estimator.main import Settings as Estimator

    env = {
        "SENSORIMOTOR_CONTROLLER_GAIN": "0.5",  # the README's old, wrong form
        "SENSORIMOTOR_GAIN": "0.5",
        "SENSORIMOTOR_BUS_ROBOT": "arm",
        "SENSORIMOTOR_CONFIG": "x.toml",
        "SENSORIMOTOR_METOD": "kalman",
    }
    assert config.unknown_environment([Controller, Estimator], env) == [
        "SENSORIMOTOR_CONTROLLER_GAIN: names no setting of these services; "
        "did you mean SENSORIMOTOR_GAIN?",
        "SENSORIMOTOR_METOD: names no setting of these services; did you mean SENSORIMOTOR_METHOD?",
    ]


def test_the_library_and_the_services_share_one_table_of_defaults():
    import inspect

    from sensorimotor import defaults
    from sensorimotor.logic.fusion import Fusion
    from sensorimotor.logic.servo import Servo
    from services.controller.main import Settings as Controller
    from services.estimator.main import Settings as Estimator

    servo = inspect.signature(Servo).parameters
    for key, value in defaults.CONTROLLER.items():
        assert getattr(Controller(), key) == value, key
        if key in servo:
            assert servo[key].default == value, key
    from sensorimotor.scenes import Scene
    from services.sim.main import Settings as Sim

    for key, value in defaults.SIM.items():
        assert getattr(Sim(), key) == value, key
    assert (
        inspect.signature(Scene).parameters["control_period"].default
        == (defaults.SIM["control_period"])
    )
    fusion = inspect.signature(Fusion).parameters
    fields = {f.name for f in dataclasses.fields(Estimator)}
    for key, value in defaults.ESTIMATOR.items():
        if key in fusion:
            assert fusion[key].default == value, key
        # every one is a setting of the service (history once was not: neither a file
        # nor the environment could set it)
        assert key in fields and getattr(Estimator(), key) == value, key
    # the pairing's defaults live in Pairing alone, and every one is a service setting
    from sensorimotor.logic.fusion import Pairing

    for f in dataclasses.fields(Pairing):
        assert f.name not in defaults.ESTIMATOR, f.name
        assert f.name in fields and getattr(Estimator(), f.name) == f.default, f.name
    assert Pairing.of(Estimator()) == Pairing()


def test_the_estimators_history_is_a_setting_that_reaches_its_fusion(monkeypatch):
    """``history`` (robot states kept for pairing) is set from the environment as every
    other setting is, reaches the service's Fusion, and is checked, naming itself."""
    from services.estimator.main import EstimatorService, parse

    for var in [v for v in __import__("os").environ if v.startswith("SENSORIMOTOR_")]:
        monkeypatch.delenv(var)
    monkeypatch.setenv("SENSORIMOTOR_HISTORY", "512")
    settings = parse([])
    assert settings.history == 512
    assert EstimatorService(settings, session=None).fusion.history == 512
    monkeypatch.setenv("SENSORIMOTOR_HISTORY", "3")
    with pytest.raises(ValueError, match="^history"):
        parse([])


def test_the_log_level_comes_from_the_flag_else_the_environment_and_is_checked():
    import logging

    from sensorimotor.config import LOG_LEVEL, log_level, service_arguments, unknown_environment

    assert log_level(environ={}) == logging.INFO
    assert log_level(environ={LOG_LEVEL: "WARNING"}) == logging.WARNING
    assert log_level("debug", environ={LOG_LEVEL: "error"}) == logging.DEBUG
    with pytest.raises(ValueError, match="SENSORIMOTOR_LOG_LEVEL: expected one of debug"):
        log_level(environ={LOG_LEVEL: "loud"})
    assert unknown_environment([], {LOG_LEVEL: "debug"}) == []  # a known variable
    root = logging.getLogger()
    old = root.level
    try:
        service_arguments("x").parse_args(["--log-level", "error"])
        assert root.level == logging.ERROR
    finally:
        root.setLevel(old)


def _clean_environment(monkeypatch):
    for var in [v for v in __import__("os").environ if v.startswith("SENSORIMOTOR_")]:
        monkeypatch.delenv(var)


def test_a_router_dials_only_what_it_is_given(monkeypatch):
    """Its section's defaults are the router's own (connect nowhere), whatever else of
    the section is set: built from BusSettings' defaults, every router given --listen
    or --robot dialled tcp/127.0.0.1:7447 and bridged its stack to whatever held it."""
    from services.router.main import parse

    _clean_environment(monkeypatch)
    assert parse([]).bus.connect == []
    assert parse(["--listen", "tcp/127.0.0.1:7462"]).bus.connect == []
    assert parse(["--listen", "tcp/127.0.0.1:7462", "--robot", "arm"]).bus.connect == []
    monkeypatch.setenv("SENSORIMOTOR_BUS_ROBOT", "arm")
    assert parse([]).bus.connect == [] and parse([]).bus.robot == "arm"
    assert parse(["--connect", "tcp/127.0.0.1:7463"]).bus.connect == ["tcp/127.0.0.1:7463"]


def test_a_section_keeps_the_defaults_its_class_declares():
    @dataclasses.dataclass
    class Own:
        bus: BusSettings = dataclasses.field(
            default_factory=lambda: BusSettings(connect=[], watchdog=5.0)
        )

    s = config.load(Own, None, {"bus.robot": "arm"}, environ={})
    assert (s.bus.robot, s.bus.connect, s.bus.watchdog) == ("arm", [], 5.0)


SHARED = """
[bus]
robot = "arm"
[controller]
gain = 0.5
[sim]
params = {stiffness = 2.0}
[estimator]
method = "broyden"
method_params = {gain = 0.4}
[camera.sensor]
rate = 10.0
"""


def test_a_shared_file_serves_every_service(tmp_path, monkeypatch):
    """One SENSORIMOTOR_CONFIG for a whole stack: [bus] for all, each its own table."""
    import importlib

    _clean_environment(monkeypatch)
    f = tmp_path / "stack.toml"
    f.write_text(SHARED)
    monkeypatch.setenv("SENSORIMOTOR_CONFIG", str(f))
    got = {}
    for name in ("router", "sim", "estimator", "controller", "recorder", "viz"):
        got[name] = importlib.import_module(f"services.{name}.main").parse([])
    from services.sensor.main import parse as sensor

    got["camera"] = sensor("camera", [])
    assert {n: s.bus.robot for n, s in got.items()} == dict.fromkeys(got, "arm")
    assert got["router"].bus.connect == []
    assert got["controller"].gain == 0.5
    assert got["sim"].params == {"stiffness": 2.0}
    assert (got["estimator"].method, got["estimator"].method_params) == ("broyden", {"gain": 0.4})
    assert got["camera"].sensor.rate == 10.0


@pytest.mark.parametrize(
    ("toml", "match"),
    [
        ("gain = 0.5\n[controller]\nlimit = 1.0\n", "gain: in a shared file .* under \\[bus\\]"),
        ("[controller]\ngainn = 0.5\n", "gainn: unknown setting"),
        ("[controller]\nbus = 3\n", "bus: expected a table"),
    ],
)
def test_a_shared_file_refuses_what_no_one_service_could_place(tmp_path, monkeypatch, toml, match):
    from services.controller.main import parse

    _clean_environment(monkeypatch)
    f = tmp_path / "stack.toml"
    f.write_text(toml)
    with pytest.raises(ValueError, match=match):
        parse(["--config", str(f)])


def test_a_setting_means_one_thing_in_every_service_that_reads_it():
    """A setting of the same name in two services (one variable, SENSORIMOTOR_<KEY>,
    sets both) has one type and one default: SENSORIMOTOR_PARAMS once meant the sim's
    scene parameters and the estimator's method parameters, and {"window": 1e8} for the
    one stopped the other."""
    import importlib

    seen: dict[str, tuple[str, object, object]] = {}
    for name in ("router", "sim", "estimator", "controller", "recorder", "viz", "sensor"):
        cls = importlib.import_module(f"services.{name}.main").Settings
        hints = typing_hints(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[f.name]):
                continue
            default = f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
            if f.name in seen:
                other, hint, d = seen[f.name]
                assert (hint, d) == (hints[f.name], default), (f.name, other, name)
            else:
                seen[f.name] = (name, hints[f.name], default)
    assert "params" in seen and seen["params"][0] == "sim"


def typing_hints(cls):
    import typing

    return typing.get_type_hints(cls)


def test_the_state_folder_is_the_robots_own_and_fresh_moves_what_it_holds_aside(tmp_path):
    from services.cli.app import claim_state_folder, state_folder

    env = {"XDG_STATE_HOME": str(tmp_path)}
    assert state_folder("arm", environ=env) == tmp_path / "sensorimotor" / "arm"
    assert state_folder("arm", str(tmp_path / "mine"), env) == tmp_path / "mine"
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "estimator.msgpack").write_bytes(b"learnt")
    (folder / "controller.state").write_bytes(b"targets")
    got, lock = claim_state_folder("arm", str(folder), fresh=True)
    try:
        assert got == folder and not (folder / "estimator.msgpack").exists()
        (aside,) = folder.glob("previous-*")
        assert (aside / "estimator.msgpack").read_bytes() == b"learnt"
        assert (aside / "controller.state").read_bytes() == b"targets"
        with pytest.raises(ValueError, match="is held by another sensorimotor up"):
            claim_state_folder("arm", str(folder), fresh=False)
    finally:
        lock.close()
    claim_state_folder("arm", str(folder), fresh=False)[1].close()  # released

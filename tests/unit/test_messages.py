"""The message schema: encode, decode, and the hot-loop Encoder, against msgpack itself."""

from pathlib import Path

import msgpack
import numpy as np
import pytest

from sensorimotor.messages import Encoder, MessageError, decode, encode

STATE = dict(
    scene="beam",
    mode="lockstep",
    names=["px", "py", "pz", "pitch"],
    clipped={"step": False, "workspace": True, "joints": False},
    holding=False,
    tracking_error=0.25,
    commands=7,
    rejected=1,
)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return a == b


def test_arrays_round_trip_bit_exactly():
    x = np.array([0.1, -2.5e-300, np.pi, 1e300])
    msg = decode(
        "robot_state",
        encode("robot_state", t=1.5, seq=2, source="sim", x=x, x_target=x, q=x[:2], **STATE),
    )
    assert msg["x"].tobytes() == x.tobytes() and msg["q"].shape == (2,)
    assert (msg.t, msg.seq, msg.source) == (1.5, 2, "sim")


def test_robot_state_poses_and_workspace_match_the_names():
    x = np.zeros(4)
    msg = decode(
        "robot_state",
        encode("robot_state", t=0, seq=0, source="sim", x=x, x_target=x, q=x, **STATE),
    )
    assert msg["x_min"] is None and msg["x_max"] is None  # optional: a robot may state none
    box = dict(x_min=-np.ones(4), x_max=np.ones(4))
    msg = decode(
        "robot_state",
        encode("robot_state", t=0, seq=0, source="sim", x=x, x_target=x, q=x, **box, **STATE),
    )
    np.testing.assert_array_equal(msg["x_max"], np.ones(4))
    bad = encode(
        "robot_state",
        t=0,
        seq=0,
        source="sim",
        x=x,
        x_target=x,
        q=x,
        x_min=-np.ones(3),
        x_max=np.ones(4),
        validate=False,
        **STATE,
    )
    with pytest.raises(MessageError, match=r"x_min: expected shape \(4,\) for 4 names, got \(3,\)"):
        decode("robot_state", bad)


def test_decode_names_the_bad_field():
    good = dict(t=0.0, seq=0, source="c")
    with pytest.raises(MessageError, match="u: missing"):
        decode("command", encode("command", **good, validate=False))
    with pytest.raises(MessageError, match="seq: expected an integer >= 0"):
        decode(
            "command", encode("command", t=0.0, seq=-1, source="c", u=np.zeros(2), validate=False)
        )
    with pytest.raises(MessageError, match="kind: expected 'command'"):
        decode(
            "command",
            encode(
                "jacobian",
                **good,
                method="m",
                features=[],
                names=[],
                jacobian=np.zeros((0, 0)),
                updates=0,
            ),
        )
    nan = msgpack.packb(
        {"v": 1, "kind": "command", **good, "u": {"shape": [1], "data": [float("nan")]}}
    )
    with pytest.raises(MessageError, match="u: "):
        decode("command", nan)


@pytest.mark.parametrize("size", [0, 1, 4, 31, 32, 5000, 9000])  # bin8, bin16, bin32 data
def test_encoder_gives_what_encode_gives(size):
    """Same decoded message, and byte for byte the same map once keys are sorted.  (The
    joint positions q carry the long arrays: a message names at most MAX_NAMES task
    coordinates.)"""
    names = [f"x{i}" for i in range(min(size, 4))]
    enc = Encoder("robot_state", "sim", scene="beam", mode="lockstep", names=names)
    x = np.linspace(-1.0, 1.0, len(names))
    q = np.linspace(-1.0, 1.0, size)
    fields = {k: v for k, v in STATE.items() if k not in ("scene", "mode", "names")}
    fast = enc(t=2.0, seq=9, x=x, x_target=x[::-1], q=q, **fields)
    slow = encode(
        "robot_state",
        t=2.0,
        seq=9,
        source="sim",
        x=x,
        x_target=x[::-1],
        q=q,
        **{**STATE, "names": names},
    )
    a, b = decode("robot_state", fast), decode("robot_state", slow)
    assert (a.t, a.seq, a.source) == (b.t, b.seq, b.source)
    assert a.fields.keys() == b.fields.keys()
    assert all(_same(a[k], b[k]) for k in a.fields)
    raw_a, raw_b = msgpack.unpackb(fast), msgpack.unpackb(slow)
    assert raw_a == raw_b  # dicts: key order does not matter, every value does


def test_encoder_small_maps_and_the_slow_path_for_other_arrays():
    enc = Encoder("command", "controller")  # 6 entries: a fixmap
    u = np.array([1, 2, 3], dtype=">i4")  # not little-endian float64: through encode's path
    msg = decode("command", enc(t=0.0, seq=1, u=u))
    np.testing.assert_array_equal(msg["u"], [1.0, 2.0, 3.0])
    assert msg["u"].dtype == np.float64


def test_encoder_checks_its_fields():
    with pytest.raises(MessageError, match="kind: unknown message kind 'telemetry'"):
        Encoder("telemetry", "sim")
    with pytest.raises(MessageError, match="colour: not a field of 'robot_state'"):
        Encoder("robot_state", "sim", colour="red")
    enc = Encoder("command", "controller")
    with pytest.raises(MessageError, match="u: missing"):
        enc(t=0.0, seq=0)
    fixed = Encoder("world_state", "sim", scene="beam", model="abc")
    with pytest.raises(MessageError, match="scene: fixed already"):
        fixed(
            t=0.0, seq=0, scene="beam", params={}, qpos=np.zeros(1), qvel=np.zeros(1), sensordata={}
        )


@pytest.mark.parametrize(
    ("request_", "match"),
    [
        ({}, "op: expected reset or set, got None"),
        ({"op": "teleport"}, "op: expected reset or set, got 'teleport'"),
        ({"op": ["reset"]}, r"op: expected reset or set, got \['reset'\]"),
        ({"op": "reset", "A0s": "zeros"}, "A0s: not a field of 'reset' .it takes A0."),
        ({"op": "set", "params": {}, "x": 1}, "x: not a field of 'set' .it takes params."),
    ],
)
def test_a_control_request_is_understood_whole_or_refused_naming_what_is_not(request_, match):
    from sensorimotor.messages import check_request

    with pytest.raises(MessageError, match=match):
        check_request(request_, {"reset": ("A0",), "set": ("params",)})


def test_a_known_request_gives_its_op():
    from sensorimotor.messages import check_request

    assert check_request({"op": "reset", "A0": "zeros"}, {"reset": ("A0",)}) == "reset"
    assert check_request({"op": "status"}, {"status": ()}) == "status"


# ------------------------------------------------------------- JSON Schemas
def _valid(value, schema: dict, defs: dict) -> bool:
    """The subset of JSON Schema that json_schema emits: $ref, anyOf, const, type,
    required, properties, additionalProperties, items."""
    if "$ref" in schema:
        return _valid(value, defs[schema["$ref"].rsplit("/", 1)[-1]], defs)
    if "anyOf" in schema:
        return any(_valid(value, s, defs) for s in schema["anyOf"])
    if "const" in schema and value != schema["const"]:
        return False
    kind = schema.get("type")
    if kind == "object":
        if not isinstance(value, dict) or not set(schema.get("required", [])) <= set(value):
            return False
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for k, v in value.items():
            if k in props:
                if not _valid(v, props[k], defs):
                    return False
            elif extra is False or (isinstance(extra, dict) and not _valid(v, extra, defs)):
                return False
        return True
    if kind == "array":
        return isinstance(value, list) and all(
            _valid(v, schema.get("items", {}), defs) for v in value
        )
    checks = {
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
        "null": lambda v: v is None,
    }
    return kind is None or checks[kind](value)


def _examples() -> dict[str, bytes]:
    """A real message of every kind, as its producer encodes it."""
    from sensorimotor.logic.loop import world_state
    from sensorimotor.scenes import make_scene
    from sensorimotor.sensors import SensorSpec, make_sensor

    scene = make_scene("planar")
    x = np.array([0.3, 1.2, 0.1, -0.2])  # STATE's four task coordinates
    tracker = make_sensor("tracker", "planar", SensorSpec())
    reading = tracker.sample(world_state(scene, 1))
    return {
        "robot_state": encode(
            "robot_state", t=0, seq=1, source="sim", x=x, x_target=x, q=x, x_min=x - 1, **STATE
        ),
        "world_state": encode("world_state", t=0, seq=1, source="sim", **scene.world_fields()),
        "command": encode("command", t=0, seq=1, source="controller", u=np.zeros(2)),
        "features": encode(
            "features", t=0, seq=2, source=tracker.id, **tracker.features(reading).fields()
        ),
        "jacobian": encode(
            "jacobian",
            t=0,
            seq=3,
            source="estimator",
            method="kalman",
            features=["u1", "v1"],
            names=["q1", "q2"],
            jacobian=np.eye(2),
            updates=4,
            unknown=None,
        ),
    }


def test_the_json_schemas_accept_real_messages_and_refuse_broken_ones():
    from sensorimotor.messages import SCHEMAS, json_schema

    examples = _examples()
    assert set(examples) == set(SCHEMAS)
    for kind, payload in examples.items():
        schema = json_schema(kind)
        body = msgpack.unpackb(payload, raw=False)
        assert _valid(body, schema, schema["$defs"]), kind
        # every field the producer wrote is described, and each required one matters
        assert set(body) <= set(schema["properties"]), kind
        for field in schema["required"]:
            assert not _valid(
                {k: v for k, v in body.items() if k != field}, schema, schema["$defs"]
            ), (kind, field)
        assert not _valid({**body, "kind": "other"}, schema, schema["$defs"])
        assert not _valid({**body, "seq": "seven"}, schema, schema["$defs"])


def test_the_schema_files_in_docs_are_what_messages_says():
    from services.cli import app as cli

    out = Path(__file__).resolve().parents[2] / "docs" / "schemas"
    assert cli.main(["schemas", "--check", "--out", str(out)]) == 0


def test_selector_parameters_are_read_by_name_and_a_configuration_is_checked():
    from sensorimotor.messages import configuration_parameter, query_format, query_parameter

    params = "format=JSON;x=0.5, 0,-1e-3,2"
    assert query_format(params) == "json" and query_parameter("a=1&x=2", "x") == "2"
    assert query_parameter(params, "y") is None and query_parameter("x=", "x") is None
    x = configuration_parameter(query_parameter(params, "x"), 4)
    assert x.tolist() == [0.5, 0.0, -1e-3, 2.0]
    assert configuration_parameter(None, 4) is None
    for bad, why in (
        ("1,2,3", "expected 4 comma-separated numbers"),
        ("1,2,3,four", "expected 4 comma-separated numbers"),
        ("1,2,inf,4", "expected finite numbers"),
        (",".join(["1" * 100] * 4), "expected 4 comma-separated numbers"),
    ):
        with pytest.raises(ValueError, match=f"^x: {why}"):
            configuration_parameter(bad, 4)

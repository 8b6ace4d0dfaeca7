"""The one message schema: msgpack maps with named, validated fields.

Every message carries::

    v       schema version (SCHEMA_VERSION)
    kind    which message it is (a key of SCHEMAS)
    t       sim time, seconds
    seq     sequence number of the producer (consumers align by t and seq, never arrival)
    source  the producing service's id

plus the fields its kind declares.  Arrays are typed: ``{"shape": [...], "data": [...]}``
(see :mod:`sensorimotor.arrays`).  :func:`decode` validates everything and raises
:class:`MessageError` naming the first bad field; services count those and carry on.

Requests to control queryables (``sim/control``, ``estimator/control``, ...) and targets
may come as msgpack or JSON: :func:`parse_request` accepts both.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from sensorimotor import arrays

SCHEMA_VERSION = 1


class MessageError(ValueError):
    """A payload that does not follow the schema; the message names the field."""


# ----------------------------------------------------------------- field checkers
# Each checker carries ``schema``: the JSON Schema of what it accepts (json_schema).
def _described(schema: dict[str, Any]) -> Callable[[Callable], Callable]:
    def mark(check: Callable) -> Callable:
        check.schema = schema
        return check

    return mark


def _array(*shape: int | None) -> Callable[[str, Any], np.ndarray]:
    def check(name, value):
        try:
            return arrays.decode(name, value, shape if shape else None)
        except ValueError as exc:
            raise MessageError(str(exc)) from exc

    dims = "(" + ", ".join("k" if s is None else str(s) for s in shape) + ")" if shape else "any"
    check.schema = {"$ref": "#/$defs/array", "description": f"a typed array of shape {dims}"}
    return check


@_described({"type": "string"})
def _str(name, value):
    if not isinstance(value, str):
        raise MessageError(f"{name}: expected a string, got {type(value).__name__}")
    return value


@_described({"type": "boolean"})
def _bool(name, value):
    if not isinstance(value, bool):
        raise MessageError(f"{name}: expected true or false, got {value!r}")
    return value


@_described({"type": "number", "description": "finite"})
def _float(name, value):
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MessageError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


@_described({"type": "integer"})
def _int(name, value):
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(f"{name}: expected an integer, got {value!r}")
    return value


#: The most names one message may carry (features, task coordinates), and the longest
#: name or id: features with 200 000 new names each once took the controller from 80 to
#: 538 MB in 8 messages, and a 1 MB calibration id on each grew the estimator's events.
MAX_NAMES = 64
MAX_NAME = 64
MAX_TEXT = 256


@_described(
    {
        "type": "array",
        "maxItems": MAX_NAMES,
        "items": {"type": "string", "minLength": 1, "maxLength": MAX_NAME},
    }
)
def _names(name, value):
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise MessageError(f"{name}: expected a list of strings")
    if len(value) > MAX_NAMES:
        raise MessageError(f"{name}: {len(value)} names, more than the {MAX_NAMES} allowed")
    if len(set(value)) != len(value):
        # ["kappa", "kappa"] twice once stopped the estimator: one row, two values
        twice = next(v for v in value if value.count(v) > 1)
        raise MessageError(f"{name}: {twice!r} more than once")
    if not all(0 < len(v) <= MAX_NAME for v in value):
        raise MessageError(f"{name}: expected names of 1 to {MAX_NAME} characters")
    return list(value)


def _text(limit: int) -> Callable[[str, Any], str]:
    """A string of at most ``limit`` characters (an id, a calibration, a reason)."""

    def check(name, value):
        if not isinstance(value, str):
            raise MessageError(f"{name}: expected a string, got {type(value).__name__}")
        if len(value) > limit:
            raise MessageError(f"{name}: {len(value)} characters, more than the {limit} allowed")
        return value

    check.schema = {"type": "string", "maxLength": limit}
    return check


#: A sim's boot id (``boot``): which sim, of any on the bus, a message belongs to.
_boot = _text(MAX_NAME)


def _map(of: Callable) -> Callable:
    def check(name, value):
        if not isinstance(value, dict):
            raise MessageError(f"{name}: expected a map")
        return {str(k): of(f"{name}.{k}", v) for k, v in value.items()}

    check.schema = {"type": "object", "additionalProperties": of.schema}
    return check


def _optional(of: Callable) -> Callable:
    def check(name, value):
        return None if value is None else of(name, value)

    check.optional = True
    check.schema = {"anyOf": [of.schema, {"type": "null"}]}
    return check


@_described({})
def _any(name, value):
    return value


#: Fields of each message kind, beyond the common header.
SCHEMAS: dict[str, dict[str, Callable]] = {
    # sim → all: the robot's task-space state
    "robot_state": {
        "scene": _str,
        "mode": _str,
        "names": _names,  # task coordinates, e.g. ["px", "py", "pz", "pitch"]
        "x": _array(None),  # measured x
        "x_target": _array(None),  # where the position interface is taking it
        # the box the position interface keeps x_target in (absent: none stated)
        "x_min": _optional(_array(None)),
        "x_max": _optional(_array(None)),
        "q": _array(None),  # joint positions
        "clipped": _map(_bool),  # step, workspace, joints
        "holding": _bool,  # watchdog: no command within command_timeout
        "tracking_error": _float,  # ‖x − x_target‖
        "commands": _int,  # commands applied so far
        "rejected": _int,  # commands rejected so far
        # the sim's boot id, new at each start, and its stack: consumers follow one sim
        # (absent: an older sim that did not say)
        "boot": _optional(_boot),
        "stack": _optional(_boot),
    },
    # sim → sensors: what a sensor needs to simulate its measurement
    "world_state": {
        "scene": _str,
        "model": _str,  # hash of the scene's model: sensors check theirs matches
        "params": _map(_float),  # scene parameters in force (stiffness, ...)
        "qpos": _array(None),
        "qvel": _array(None),
        "sensordata": _map(_array(None)),  # MuJoCo sensors by name (wrist force, torque)
        "boot": _optional(_boot),  # as robot_state's
        "stack": _optional(_boot),
    },
    # controller → sim
    "command": {
        "u": _array(None),
        "boot": _optional(_boot),  # the sim it answers (absent: any; a sim refuses another's)
    },
    # sensor → estimator, controller.  t and state_seq are those of the world state
    # measured; y is absent when there is no measurement, and reason says why.
    "features": {
        "sensor": _text(MAX_NAME),  # the sensor's id
        "modality": _text(MAX_NAME),  # what it measures: shape, orientation, force, ultrasound
        "names": _names,  # feature names, e.g. ["kappa", "theta"]
        "y": _optional(_array(None)),
        "reason": _optional(_text(MAX_TEXT)),  # "dropout", or why it could not measure
        "sigma": _array(None),  # declared noise σ per feature
        "calibration": _text(MAX_TEXT),  # changes when its calibration is announced changed
        "state_seq": _int,
        "boot": _optional(_boot),  # the sim whose world state it measured
        # what the sensor declares of its timing: measurements per sim second (absent or
        # 0: every world state) and its added latency, s (consumers judge its freshness
        # in its own periods)
        "rate": _optional(_float),
        "latency": _optional(_float),
    },
    # estimator → controller
    "jacobian": {
        "method": _str,
        "features": _names,  # row names
        "names": _names,  # column names (task coordinates)
        "jacobian": _array(None, None),
        "updates": _int,
        # columns the estimator knows nothing of: zero in A0 and never excited since
        # (absent: none); the controller explores them
        "unknown": _optional(_names),
        # seq of the newest robot state the estimator had (absent: none yet); a replay
        # starts where the live estimator did
        "state_seq": _optional(_int),
        # state_seq of the sample behind update number ``updates`` (absent: none yet):
        # where a replay's inputs and the live estimator's part
        "sample_seq": _optional(_int),
        "boot": _optional(_boot),  # the sim the estimator follows
    },
}


#: The key (under ``sensorimotor/<robot>/``) each message kind is put on.
KIND_KEYS = {
    "robot_state": "robot/state",
    "world_state": "world/state",
    "command": "robot/command",
    "features": "sensors/<sensor>/features",
    "jacobian": "estimator/jacobian",
}
#: The header every message carries (``encode``), with its JSON Schema.
HEADER: dict[str, dict[str, Any]] = {
    "v": {"const": SCHEMA_VERSION, "description": "schema version"},
    "kind": {"type": "string"},
    "t": {"type": "number", "description": "sim time, s"},
    "seq": {"type": "integer"},
    "source": {"type": "string", "description": "the producing service"},
}
#: A typed array (:mod:`sensorimotor.arrays`): nested lists in JSON, raw float64 bytes
#: (``dtype`` "<f8") on the hot msgpack paths.
ARRAY_SCHEMA = {
    "type": "object",
    "required": ["shape", "data"],
    "properties": {
        "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
        "dtype": {"const": arrays.DTYPE},
        "data": {"description": "a flat list of numbers, or the float64 bytes"},
    },
    "additionalProperties": False,
}


def json_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema (2020-12) of message ``kind``, from :data:`SCHEMAS`: the same
    checkers that decode it describe it, so the two cannot drift apart."""
    if kind not in SCHEMAS:
        raise MessageError(f"kind: unknown message kind {kind!r}")
    fields = SCHEMAS[kind]
    props = {**HEADER, **{k: c.schema for k, c in fields.items()}}
    props["kind"] = {"const": kind}
    required = [*HEADER, *(k for k, c in fields.items() if not getattr(c, "optional", False))]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": kind,
        "description": f"sensorimotor {kind!r} message: msgpack on the bus, schema "
        f"v{SCHEMA_VERSION}; on key {KIND_KEYS[kind]}",
        "type": "object",
        "required": required,
        "properties": props,
        "$defs": {"array": ARRAY_SCHEMA},
    }


def _check_features(fields: dict[str, Any]) -> None:
    k = len(fields["names"])
    if fields["y"] is not None and fields["y"].shape != (k,):
        raise MessageError(f"y: expected shape ({k},) for {k} names, got {fields['y'].shape}")
    if fields["sigma"].shape != (k,):
        raise MessageError(f"sigma: expected shape ({k},), got {fields['sigma'].shape}")
    if fields["y"] is None and not fields["reason"]:
        raise MessageError("reason: required when there is no y")


def _check_jacobian(fields: dict[str, Any]) -> None:
    shape = (len(fields["features"]), len(fields["names"]))
    if fields["jacobian"].shape != shape:
        raise MessageError(f"jacobian: expected shape {shape}, got {fields['jacobian'].shape}")
    stray = sorted(set(fields["unknown"] or ()) - set(fields["names"]))
    if stray:
        raise MessageError(f"unknown: {stray} are not among the names {fields['names']}")


def _check_robot_state(fields: dict[str, Any]) -> None:
    n = len(fields["names"])
    for name in ("x", "x_target", "x_min", "x_max"):
        v = fields[name]
        if v is not None and v.shape != (n,):
            raise MessageError(f"{name}: expected shape ({n},) for {n} names, got {v.shape}")


#: Checks across the fields of one message, run after each field's own check.
_CROSS_CHECKS: dict[str, Callable[[dict[str, Any]], None]] = {
    "robot_state": _check_robot_state,
    "features": _check_features,
    "jacobian": _check_jacobian,
}


@dataclass(frozen=True)
class Message:
    """A decoded, validated message."""

    kind: str
    t: float
    seq: int
    source: str
    fields: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


@dataclass(frozen=True)
class Features:
    """A ``features`` message as a typed record, made once at the edge (:meth:`of`) and
    by name everywhere else.

    Attributes
    ----------
    sensor : str
        The sensor's id.
    t : float
        Sim time of the world state measured.
    state_seq : int
        ``seq`` of that world state.
    names : list of str, shape (k,)
    y : ndarray, shape (k,), or None
        None when there is no measurement; ``reason`` says why.
    sigma : ndarray, shape (k,)
        Declared noise σ per feature.
    calibration : str
    reason : str or None
    modality : str or None
    boot : str or None
        The boot id of the sim whose world state was measured (None: not said).
    rate, latency : float or None
        The sensor's declared rate (per sim second; 0: every world state) and added
        latency (s); None: not said.
    """

    sensor: str
    t: float
    state_seq: int
    names: list[str]
    y: np.ndarray | None
    sigma: np.ndarray
    calibration: str
    reason: str | None = None
    modality: str | None = None
    boot: str | None = None
    rate: float | None = None
    latency: float | None = None

    @classmethod
    def of(cls, msg: Message) -> Features:
        """The record of a decoded ``features`` message."""
        if msg.kind != "features":
            raise MessageError(f"kind: expected features, got {msg.kind!r}")
        f = msg.fields
        return cls(
            sensor=f["sensor"],
            t=msg.t,
            state_seq=f["state_seq"],
            names=f["names"],
            y=f["y"],
            sigma=f["sigma"],
            calibration=f["calibration"],
            reason=f["reason"],
            modality=f["modality"],
            boot=f["boot"],
            rate=f["rate"],
            latency=f["latency"],
        )

    def fields(self) -> dict[str, Any]:
        """The message's fields (for :func:`encode`, with ``t`` and the header)."""
        return {
            "sensor": self.sensor,
            "modality": self.modality,
            "names": list(self.names),
            "y": self.y,
            "reason": self.reason,
            "sigma": self.sigma,
            "calibration": self.calibration,
            "state_seq": self.state_seq,
            **({} if self.boot is None else {"boot": self.boot}),
            **({} if self.rate is None else {"rate": self.rate}),
            **({} if self.latency is None else {"latency": self.latency}),
        }


_SCALARS = (float, int, str, bool, bytes, type(None))


def _plain(value):
    if type(value) in _SCALARS:  # the common case first: this runs for every field
        return value
    if isinstance(value, np.ndarray):
        return arrays.encode(value, binary=True)
    if isinstance(value, np.floating | np.integer | np.bool_):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _default(value):
    """msgpack's hook for what it cannot pack itself: arrays and numpy scalars (dicts,
    lists and Python scalars go through msgpack's C packer untouched)."""
    if isinstance(value, np.ndarray):
        return arrays.encode(value, binary=True)
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode a {type(value).__name__} in a message")


def encode(kind: str, *, t: float, seq: int, source: str, validate: bool = True, **fields) -> bytes:
    """Encode a message of ``kind``; numpy arrays become typed arrays.

    With ``validate`` (the default) the result is decoded again against the schema, so
    that no service publishes a message its peers would reject; hot loops whose messages
    the tests validate pass ``validate=False``.
    """
    if kind not in SCHEMAS:
        raise MessageError(f"kind: unknown message kind {kind!r}")
    body = {
        "v": SCHEMA_VERSION,
        "kind": kind,
        "t": float(t),
        "seq": int(seq),
        "source": source,
        **fields,
    }
    try:
        payload = msgpack.packb(body, use_bin_type=True, default=_default)
    except TypeError as exc:
        raise MessageError(f"{kind}: {exc}") from exc
    if validate:
        decode(kind, payload)
    return payload


class Encoder:
    """One producer's encoder of one message kind, for a loop that publishes every period.

    The header (``v``, ``kind``, ``source``) and the fields given as ``fixed`` (those that
    never change, such as the scene's name or the task coordinates' names) are packed
    once; each call packs only ``t``, ``seq`` and the fields it is given.  The bytes are
    the same msgpack map :func:`encode` makes, with its keys in another order, so
    :func:`decode` cannot tell them apart.  The first message is checked against the
    schema, as ``encode`` checks every one.

    >>> enc = Encoder("command", "controller")
    >>> decode("command", enc(t=0.5, seq=3, u=np.zeros(2)))["u"].shape
    (2,)
    """

    def __init__(self, kind: str, source: str, **fixed):
        if kind not in SCHEMAS:
            raise MessageError(f"kind: unknown message kind {kind!r}")
        for name in fixed:
            if name not in SCHEMAS[kind]:
                raise MessageError(f"{name}: not a field of {kind!r} messages")
        self.kind = kind
        self._fixed = frozenset(fixed)
        pack = msgpack.Packer(use_bin_type=True, default=_default).pack
        head = {"v": SCHEMA_VERSION, "kind": kind, "source": source, **fixed}
        self._head = b"".join(pack(k) + pack(v) for k, v in head.items())
        self._count = len(head)
        self._pack = msgpack.Packer(use_bin_type=True, default=_default).pack
        self._keys: dict[str, bytes] = {}
        self._checked = False

    def __call__(self, *, t: float, seq: int, **fields) -> bytes:
        if not self._fixed.isdisjoint(fields):  # a second copy of a key would win silently
            raise MessageError(f"{sorted(self._fixed & fields.keys())[0]}: fixed already")
        rest = {"t": float(t), "seq": int(seq)}
        arrays_ = []
        for name, value in fields.items():
            if type(value) is np.ndarray and value.ndim == 1 and value.dtype.str == arrays.DTYPE:
                arrays_ += (self._key(name), _vector_head(value.size), value.tobytes())
            else:
                rest[name] = value
        body = self._pack(rest)
        # body is a map of its own: swap its header (1 byte below 16 entries, else 3) for
        # one that counts the packed head and the arrays too.
        n = self._count + len(rest) + len(arrays_) // 3
        head = bytes((0x80 | n,)) if n < 16 else b"\xde" + n.to_bytes(2, "big")
        payload = b"".join((head, self._head, body[1 if len(rest) < 16 else 3 :], *arrays_))
        if not self._checked:
            decode(self.kind, payload)
            self._checked = True
        return payload

    def _key(self, name: str) -> bytes:
        key = self._keys.get(name)
        if key is None:
            key = self._keys[name] = self._pack(name)
        return key


@functools.lru_cache(maxsize=64)
def _vector_head(size: int) -> bytes:
    """The packed form of an encoded float64 vector of ``size``, all but its raw bytes
    (which go last): what :func:`arrays.encode` gives, packed by msgpack."""
    return msgpack.packb(arrays.encode(np.zeros(size), binary=True))[: -8 * size or None]


#: What handling one hostile input may raise.  Every input path of a service (its
#: subscribers, queryables, snapshot and files) catches these: no message stops it.
INPUT_ERRORS = (
    ValueError,  # MessageError included
    TypeError,
    KeyError,
    IndexError,
    AttributeError,
    ArithmeticError,
    RecursionError,
    MemoryError,
)
#: Decoding limits, checked before and while parsing: the payload's size, the length of
#: any one array, map or string, and the depth of nesting (a typed array is depth 2).
MAX_PAYLOAD = 4 << 20
MAX_LENGTH = 1 << 20
MAX_DEPTH = 12


def _bounded(data: bytes) -> bytes:
    if len(data) > MAX_PAYLOAD:
        raise MessageError(f"payload: {len(data)} bytes, more than the {MAX_PAYLOAD} allowed")
    return data


def _unpack(data: bytes):
    """msgpack with the limits: the lengths while parsing, the depth after."""
    return _shallow(
        msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=False,
            max_str_len=MAX_LENGTH,
            max_bin_len=MAX_PAYLOAD,
            max_array_len=MAX_LENGTH,
            max_map_len=MAX_LENGTH,
            max_ext_len=0,
        )
    )


def _shallow(body):
    """``body`` if it nests at most ``MAX_DEPTH`` deep (walked without recursion)."""
    # (msgpack makes only dict, list and plain scalars: exact type tests, a tight loop;
    # this runs on every message of every service, and of a replay)
    nested, keys = (dict, list, tuple), (str, int, float, bool)
    if type(body) not in nested:
        return body
    stack = [(body, 1)]
    while stack:
        v, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise MessageError(f"payload: nested deeper than {MAX_DEPTH}")
        if type(v) is dict:
            for k in v:
                if type(k) not in keys:
                    raise MessageError("payload: map keys must be strings or numbers")
            v = v.values()
        for c in v:
            if type(c) in nested:
                stack.append((c, depth + 1))
    return body


def decode(kind: str, payload: bytes) -> Message:
    """Decode and validate; raises :class:`MessageError` naming the first bad field."""
    try:
        body = _unpack(_bounded(bytes(payload)))
    except MessageError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError(f"payload: not a msgpack message ({type(exc).__name__})") from exc
    if not isinstance(body, dict):
        raise MessageError("payload: expected a msgpack map")
    if body.get("v") != SCHEMA_VERSION:
        raise MessageError(f"v: expected schema version {SCHEMA_VERSION}, got {body.get('v')!r}")
    if body.get("kind") != kind:
        raise MessageError(f"kind: expected {kind!r}, got {body.get('kind')!r}")
    for key in ("t", "seq", "source"):
        if key not in body:
            raise MessageError(f"{key}: missing")
    t = _float("t", body["t"])
    if t < 0:
        raise MessageError(f"t: expected a sim time >= 0, got {t}")
    seq = _int("seq", body["seq"])
    if seq < 0:
        raise MessageError(f"seq: expected an integer >= 0, got {seq}")
    source = _str("source", body["source"])
    fields = {}
    for name, check in SCHEMAS[kind].items():
        if name not in body:
            if getattr(check, "optional", False):
                fields[name] = None
                continue
            raise MessageError(f"{name}: missing")
        fields[name] = check(name, body[name])
    if kind in _CROSS_CHECKS:
        _CROSS_CHECKS[kind](fields)
    return Message(kind, t, seq, source, fields)


# ------------------------------------------------------------------- requests
def parse_request(payload: bytes | None) -> dict[str, Any]:
    """A control request or target as a dict, from msgpack or JSON.

    Raises
    ------
    MessageError
        When the payload is neither, or is not a map.
    """
    data = _bounded(bytes(payload or b""))
    if not data.strip():
        return {}
    body = None
    first = data[0]
    if 0x80 <= first <= 0x8F or first in (0xDE, 0xDF):
        try:
            body = _unpack(data)
        except MessageError:
            raise
        except Exception:
            body = None
    if body is None:
        try:
            body = _shallow(json.loads(data.decode("utf-8")))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise MessageError("payload: expected a JSON object or a msgpack map") from exc
    if not isinstance(body, dict):
        raise MessageError("payload: expected a JSON object or a msgpack map")
    return body


def check_request(request: dict[str, Any], ops: dict[str, tuple[str, ...]]) -> str:
    """The ``op`` of a control request, once it and every field are known: ``ops`` maps
    each op to the fields it takes.  MessageError naming the unknown op or the first
    unknown field, so that a request is never half understood (``{"op": "reset",
    "A0s": ...}`` must not reset from the default)."""
    op = request.get("op")
    if not isinstance(op, str) or op not in ops:
        names = list(ops)
        either = " or ".join([", ".join(names[:-1]), names[-1]] if len(names) > 1 else names)
        raise MessageError(f"op: expected {either}, got {op!r}")
    unknown = sorted(set(request) - {"op"} - set(ops[op]), key=str)
    if unknown:
        takes = ", ".join(ops[op]) or "no other field"
        raise MessageError(f"{unknown[0]}: not a field of {op!r} (it takes {takes})")
    return op


#: The encoding every put and reply carries (a Zenoh encoding's string), so that tools
#: that do not know this schema but read encodings (recorders, viewers) can decode them.
MSGPACK = "application/msgpack"
JSON = "application/json"


def reply_encoding(fmt: str | None) -> str:
    """The encoding of :func:`reply_payload` for ``fmt``."""
    return JSON if fmt == "json" else MSGPACK


def decode_any(payload: bytes) -> Any:
    """Any payload on the bus, for tools that print it: msgpack (within the limits), else
    JSON, else the text itself; typed arrays become nested lists."""
    try:
        return _jsonable(_unpack(_bounded(payload)))
    except INPUT_ERRORS:
        pass
    try:
        return json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        return payload.decode(errors="replace")


def reply_payload(body: dict[str, Any], fmt: str | None) -> bytes:
    """Encode a reply as JSON (``fmt == "json"``) or msgpack (default)."""
    body = _plain(body)
    if fmt == "json":
        return json.dumps(_jsonable(body)).encode()
    return msgpack.packb(body, use_bin_type=True)


def _jsonable(value):
    """Typed arrays become nested lists in JSON replies, for people and plain clients."""
    if isinstance(value, dict):
        if arrays.is_encoded(value):
            return arrays.decode("array", value).tolist()
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value


def query_parameter(parameters, name: str) -> str | None:
    """The selector parameter ``name`` of a query (``key?format=json;x=0.1,0,0.3,0``:
    ``;`` or ``&`` between them), stripped; None when absent or empty."""
    text = str(parameters or "")
    for part in text.replace(";", "&").split("&"):
        k, _, v = part.partition("=")
        if k.strip() == name:
            return v.strip() or None
    return None


def query_format(parameters) -> str | None:
    """The ``format`` selector parameter of a query (``key?format=json``)."""
    fmt = query_parameter(parameters, "format")
    return None if fmt is None else fmt.lower()


def configuration_parameter(text: str | None, n: int, name: str = "x") -> np.ndarray | None:
    """A configuration given in a selector, ``x=0.1,0,0.3,0``: n finite numbers, comma
    separated (None when absent).  ValueError naming ``name`` and what was expected."""
    if text is None:
        return None
    parts = text.split(",")
    if len(text) > 64 * max(n, 1) or len(parts) != n:
        raise ValueError(f"{name}: expected {n} comma-separated numbers, got {text[:80]!r}")
    try:
        x = np.array([float(v) for v in parts])
    except ValueError:
        raise ValueError(
            f"{name}: expected {n} comma-separated numbers, got {text[:80]!r}"
        ) from None
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: expected finite numbers, got {text[:80]!r}")
    return x

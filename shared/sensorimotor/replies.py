"""What each queryable answers: the top level of every reply, as a JSON Schema (written
to docs/schemas/replies/ by ``sensorimotor schemas``) and checked against the stack's
real replies by the tests (:func:`problems`).  Every reply is a map; a refused request
is ``{"ok": false, "error": "<field>: what was expected"}`` on every key.

Types are JSON's: a field given ``("number", "null")`` may be null.  Nested maps are
described, not spelled out (their fields follow the services' own reports)."""

from __future__ import annotations

from typing import Any

S, N, I, B, A, O, Z = "string", "number", "integer", "boolean", "array", "object", "null"

#: key (under the robot) → (what it is, {field: (JSON types, description)}).  Every
#: field listed is in every successful reply.
REPLIES: dict[str, tuple[str, dict[str, tuple[tuple[str, ...], str]]]] = {
    "estimator/state": (
        "the estimator's whole state (?format=json for JSON)",
        {
            "method": ((S,), "the estimation method"),
            "kind": ((S,), "instantaneous, kalman, distributed, parametric..."),
            "scene": ((S,), "the scene"),
            "features": ((A,), "row names of Â"),
            "names": ((A,), "column names of Â (task coordinates)"),
            "jacobian": ((A,), "Â, m × n, feature units per task unit"),
            "A0": ((A,), "the A0 it started from"),
            "A0_source": ((S,), "scene or given"),
            "unknown_columns": ((A,), "columns not yet excited (the controller explores)"),
            "exploring": ((B, Z), "the distributed units' exploration under way"),
            "updates": ((I,), "updates of Â since the start or the last reset"),
            "counters": ((O,), "the method's own counters"),
            "t": ((N, Z), "sim time of the newest robot state"),
            "x": ((A, Z), "the newest robot state's x"),
            "owners": ((O,), "feature → the sensor whose samples are used"),
            "conflicts": ((O,), "feature → sensors that send it, the owner first"),
            "sensors": ((O,), "sensor id → kind, features, counts, NIS, first_seq..."),
            "events": ((A,), "the last 200 events: takeovers, recalibrations, restarts"),
            "inflations": ((I,), "covariance inflations (Kalman)"),
            "switches": ((I,), "method switches"),
            "waiting": ((I,), "features waiting for their robot state"),
            "settings": ((O,), "method, params, A0, motion, pairing: what a replay needs"),
            "rejected_messages": ((O,), "messages refused, by kind (foreign: another sim's)"),
            "errors": ((I,), "faults of the loop's own work, each logged; it goes on"),
            "sim": ((O,), "the sim followed: boot, refused (by boot), handovers"),
            "roster": ((O,), "the sensors that are part of the stack, and strangers"),
            "snapshots": ((O,), "saved, loaded, path, on_trial"),
            "overruns": ((I,), "inputs dropped because the loop was behind"),
        },
    ),
    "estimator/control": (
        "reset, switch, save, load, explore: the outcome",
        {"ok": ((B,), "true"), "op": ((S,), "the op done")},
    ),
    "controller/state": (
        "the controller's state",
        {
            "status": ((S,), "converging, converged, holding, exploring, recovering..."),
            "reason": ((S, Z), "why, when it holds or makes no progress"),
            "target": ((A,), "y*"),
            "features": ((A, Z), "the latest y"),
            "names": ((A,), "feature names"),
            "error_norm": ((N, Z), "‖y − y*‖, scaled"),
            "initial_error_norm": ((N, Z), "‖e₀‖ when the target was set"),
            "gains": ((O,), "gain, limit, damping"),
            "error_scale": ((A,), "each feature's scale"),
            "converged_relative": ((B,), "within converged_fraction of e₀"),
            "within_tolerance": ((B,), "within each feature's absolute tolerance"),
            "tolerance": ((A,), "the absolute tolerance per feature, in its units"),
            "u": ((A,), "the last action"),
            "pose": ((A, Z), "the robot's x"),
            "at_bounds": ((O,), "coordinates pinned at the workspace box"),
            "conditioning": ((O,), "cond(Â), and whether it is near-singular"),
            "jacobian_method": ((S, Z), "the method of the Â in use"),
            "counts": ((O,), "commands, holds, probes, explorations..."),
            "commands_sent": ((I,), "commands published"),
            "rejected_messages": ((O,), "messages refused, by kind (foreign: another sim's)"),
            "sim": ((O,), "the sim followed: boot, refused (by boot), handovers"),
            "roster": ((O,), "the sensors that are part of the stack, and strangers"),
        },
    ),
    "controller/control": (
        "gains (and tours) at run time: the gains now",
        {"ok": ((B,), "true")},
    ),
    "controller/target": (
        "y* now (a query with a payload sets it)",
        {"target": ((A,), "y*"), "features": ((A,), "feature names")},
    ),
    "sim/jacobian": (
        "the ground-truth Jacobian, for evaluation only (rate-limited)",
        {
            "jacobian": ((A,), "A, m × n"),
            "features": ((A,), "row names"),
            "units": ((A,), "each row's unit"),
            "y": ((A,), "the noise-free features"),
            "x": ((A,), "the robot's x"),
            "names": ((A,), "column names"),
            "t": ((N,), "sim time"),
            "seq": ((I,), "the robot state's seq"),
        },
    ),
    "sim/control": (
        "reset, set, perturb, status: the outcome (status: the sim's counters)",
        {"ok": ((B,), "true"), "op": ((S,), "the op done")},
    ),
    "sensors/<sensor>/info": (
        "the sensor's announcement",
        {
            "id": ((S,), "its id"),
            "kind": ((S,), "camera, tracker, force, ultrasound"),
            "modality": ((S,), "what it measures"),
            "scene": ((S,), "the scene"),
            "features": ((A,), "the features it sends"),
            "units": ((A,), "their units"),
            "noise": ((O,), "declared σ, added σ, model"),
            "rate": ((N,), "Hz (0: every world state)"),
            "latency": ((N,), "s"),
            "dropout": ((N,), "probability"),
            "calibration": ((O,), "id, pose and believed pose, hash"),
            "counts": ((O,), "measured, published, dropouts, lost, rejected"),
        },
    ),
    "sensors/<sensor>/control": (
        "relocate, set: the outcome and the info after it",
        {"ok": ((B,), "true"), "op": ((S,), "the op done"), "info": ((O,), "as info")},
    ),
    "up/state": (
        "sensorimotor up: its processes",
        {"services": ((O,), "name → pid, restarts, last exit, next restart")},
    ),
    "recorder/control": (
        "start, stop, status, split: the outcome",
        {"ok": ((B,), "true"), "op": ((S,), "the op done")},
    ),
}

#: The reply to a refused request, on every queryable.
ERROR = {
    "ok": ((B,), "false"),
    "error": ((S,), "the field named first, then what was expected"),
}


def _props(fields: dict[str, tuple[tuple[str, ...], str]]) -> dict[str, Any]:
    return {
        name: {"type": list(types) if len(types) > 1 else types[0], "description": text}
        for name, (types, text) in fields.items()
    }


def reply_schema(key: str) -> dict[str, Any]:
    """The JSON Schema (2020-12) of ``key``'s reply: a success, or the error reply."""
    if key not in REPLIES:
        raise ValueError(f"key: expected one of {', '.join(REPLIES)}, got {key!r}")
    what, fields = REPLIES[key]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{key} reply",
        "description": f"sensorimotor {key}: {what}; msgpack, or JSON with ?format=json",
        "oneOf": [
            {"type": "object", "required": list(fields), "properties": _props(fields)},
            {
                "type": "object",
                "required": list(ERROR),
                "properties": _props(ERROR),
                "additionalProperties": False,
            },
        ],
    }


_JSON_TYPES = {
    S: str,
    N: (int, float),
    I: int,
    B: bool,
    A: list,
    O: dict,
    Z: type(None),
}


def _is(value, t: str) -> bool:
    if t in (N, I) and isinstance(value, bool):
        return False
    return isinstance(value, _JSON_TYPES[t])


def problems(key: str, body: Any) -> list[str]:
    """What is wrong with ``body`` as a successful reply of ``key`` (the key pattern,
    ``sensors/<sensor>/info`` for any sensor's): a missing field, a field of another
    type.  Empty: it is what the schema says."""
    _, fields = REPLIES[key]
    if not isinstance(body, dict):
        return [f"expected a map, got {type(body).__name__}"]
    out = []
    for name, (types, _) in fields.items():
        if name not in body:
            out.append(f"{name}: missing")
        elif not any(_is(body[name], t) for t in types):
            out.append(f"{name}: expected {' or '.join(types)}, got {type(body[name]).__name__}")
    return out

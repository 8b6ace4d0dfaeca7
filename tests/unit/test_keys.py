"""The key contract is declared once (``keys.CONTRACT``): what the services check
requests against, what the access control and the design doc's table are made of."""

from __future__ import annotations

import pytest

from sensorimotor import keys
from sensorimotor.keys import CONTRACT, Keys
from sensorimotor.messages import SCHEMAS, MessageError, check_request
from sensorimotor.replies import REPLIES
from tests.harness import ROOT, python


def test_every_entry_is_whole_and_consistent():
    assert len({k.key for k in CONTRACT}) == len(CONTRACT)
    for k in CONTRACT:
        assert k.kind in keys.KINDS, k
        queryable = "queryable" in k.kind
        assert (k.access in keys.ACCESS) == queryable, k  # an access, for queryables only
        assert bool(k.ops) <= (k.access == "control"), k  # ops, for controls only
        if k.kind == "put":
            assert k.message in SCHEMAS, k  # every put carries a message kind of the schema
    # the queryables are the ones whose replies have schemas, no more and no fewer
    assert {k.key for k in CONTRACT if "queryable" in k.kind} == set(REPLIES)
    assert (
        keys.STATE_QUERYABLES == tuple(k.pattern for k in CONTRACT if k.access == "state")
        and "sensors/*/info" in keys.STATE_QUERYABLES
    )
    assert "controller/target" in keys.CONTROL_QUERYABLES and len(keys.CONTROL_QUERYABLES) == 6


def test_every_fixed_key_has_its_expression_on_keys():
    k = Keys("arm1")
    for spec in CONTRACT:
        if "<" in spec.key:
            continue
        assert getattr(k, spec.key.replace("/", "_")) == f"sensorimotor/arm1/{spec.key}"
    assert k.features("camera") == "sensorimotor/arm1/sensors/camera/features"
    assert keys.spec("sensors/<sensor>/info").pattern == "sensors/*/info"
    with pytest.raises(KeyError, match="not in the contract"):
        keys.spec("robot/status")


def test_a_services_ops_are_the_contracts_and_requests_are_checked_against_them():
    from sensorimotor.sensors.base import Sensor, _Extrinsics
    from services.controller.main import ControllerService
    from services.estimator.main import EstimatorService as Estimator
    from services.recorder.main import RecorderService
    from services.sim.main import Sim

    for cls, key in (
        (Estimator, "estimator/control"),
        (ControllerService, "controller/control"),
        (RecorderService, "recorder/control"),
        (Sim, "sim/control"),
    ):
        assert dict(cls.OPS) == dict(keys.spec(key).ops), key
    assert dict(_Extrinsics.ops) == dict(keys.spec("sensors/<sensor>/control").ops)
    assert list(Sensor.ops) == ["set"]
    with pytest.raises(TypeError):  # read-only: no service can add an op of its own
        Estimator.OPS["wipe"] = ()
    assert check_request({"op": "save", "path": "a"}, Estimator.OPS) == "save"
    with pytest.raises(MessageError, match="A0s: not a field of 'reset' .it takes A0."):
        check_request({"op": "reset", "A0s": 1}, Estimator.OPS)
    with pytest.raises(KeyError, match="has no op 'wipe'"):
        keys.ops("sim/control", only=("wipe",))


def test_the_design_docs_table_is_the_contract():
    done = python("-m", "sensorimotor.keys", "--check")
    assert done.returncode == 0, done.stderr
    text = (ROOT / "docs" / "design.md").read_text()
    assert keys.rendered(text) == text
    for k in CONTRACT:
        assert f"| `{k.key}` |" in text
    # a change to the contract is a stale table until it is written again
    stale = text.replace("| `robot/command` | put |", "| `robot/command` | queryable |")
    assert keys.rendered(stale) == text != stale
    with pytest.raises(ValueError, match="keys:begin"):
        keys.rendered("no markers")

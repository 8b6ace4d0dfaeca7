"""The secure profile's access-control list, read as Zenoh's router reads it: who may
send which message on which key (sensorimotor.secure)."""

from __future__ import annotations

import fnmatch

from sensorimotor.keys import CONTROL_QUERYABLES
from sensorimotor.secure import IDENTITIES, SENSORS, access_control


def allowed(acl: dict, identity: str, message: str, key: str) -> bool:
    """Whether an ingress ``message`` on ``key`` from ``identity`` matches an allow rule
    of one of its policies (the default is deny).  Key expressions here use ``*`` for
    one chunk and a final ``**``, which fnmatch's ``*`` covers for these keys."""
    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        if identity not in policy["subjects"]:
            continue
        for rule in (rules[r] for r in policy["rules"]):
            if message in rule["messages"] and "ingress" in rule["flows"]:
                for expr in rule["key_exprs"]:
                    pattern = expr.replace("**", "*")
                    if fnmatch.fnmatchcase(key, pattern) and (
                        "**" in expr or key.count("/") == expr.count("/")
                    ):
                        return True
    return False


ACL = access_control("robot")
K = "sensorimotor/robot/"


def test_the_default_is_deny_and_every_identity_needs_its_name_and_its_certificate():
    """A listening router knows every peer by both; it has no subject for the router
    certificate, which with any password once got every right."""
    assert ACL["enabled"] and ACL["default_permission"] == "deny"
    for s in ACL["subjects"]:
        assert s["cert_common_names"] == [s["id"]] and s["usernames"] == [s["id"]]
    assert {s["id"] for s in ACL["subjects"]} == set(IDENTITIES) - {"router"}


def test_only_a_dialling_router_knows_the_router_it_dialled_by_its_certificate_alone():
    dials = access_control("robot", dials=True)
    alone = [s for s in dials["subjects"] if "usernames" not in s]
    assert alone == [{"id": "router", "cert_common_names": ["router"]}]
    assert allowed(dials, "router", "put", K + "robot/command")
    assert not any("usernames" not in s for s in ACL["subjects"])


def test_only_the_controller_and_a_linked_router_may_command_the_robot():
    may = {i for i in IDENTITIES if allowed(ACL, i, "put", K + "robot/command")}
    assert may == {"controller", "link"}


def test_a_sensor_may_put_only_its_own_features_and_hold_only_its_own_token():
    for sensor in SENSORS:
        for other in SENSORS:
            key = K + f"sensors/{other}/features"
            assert allowed(ACL, sensor, "put", key) == (other == sensor), (sensor, other)
            token = K + f"alive/{other}"
            assert allowed(ACL, sensor, "liveliness_token", token) == (other == sensor)
    assert not allowed(ACL, "observer", "liveliness_token", K + "alive/camera")
    assert not allowed(ACL, "estimator", "liveliness_token", K + "alive/controller")


def test_only_the_operator_may_ask_the_control_queryables_and_everyone_may_read():
    for q in CONTROL_QUERYABLES:
        key = K + q.replace("*", "camera")
        may = {i for i in IDENTITIES if allowed(ACL, i, "query", key)}
        assert may == {"operator", "link"}, q
    for i in set(IDENTITIES) - {"router"}:
        assert allowed(ACL, i, "query", K + "controller/state")
        assert allowed(ACL, i, "declare_subscriber", K + "robot/state")
    assert not allowed(ACL, "observer", "put", K + "controller/target")
    assert allowed(ACL, "operator", "put", K + "controller/target")
    # Another robot's keys are outside this ACL's rules altogether.
    assert not allowed(ACL, "controller", "put", "sensorimotor/other/robot/command")

"""The secure profile's Zenoh configurations: TLS with client certificates, a user and
password per identity, and an access-control list derived from the key contract.

    python -m sensorimotor.secure OUT [--robot ID] [--prefix DIR]

writes, into OUT (next to the certificates that ``deploy/secure/make-secrets.sh`` made
there with openssl), ``router.json5``, ``users.txt`` (the router's ``user:password``
dictionary) and one ``<identity>.json5`` client configuration per identity below.  Each
file names its certificates under ``--prefix`` (default: OUT itself; the compose override
uses ``/run/secrets``, where Docker mounts the secrets).

Who may do what (every rule is one of Zenoh's ``access_control`` rules, checked by the
router; the default is deny):

=============  ===========================================================================
identity       may, besides reading (subscribe, liveliness, the state queryables)
=============  ===========================================================================
sim            put robot/state, world/state; serve sim/jacobian, sim/control; alive/sim
<sensor>       put sensors/<sensor>/features; serve its info and control; alive/<sensor>
estimator      put estimator/jacobian; serve estimator/state, estimator/control
controller     put robot/command; serve controller/target, state, control
operator       query every */control queryable and controller/target (a query with a
               payload sets y*); put controller/target; serve up/state
observer       nothing more
link           everything: the router of another host that dials this one (the compute
               host's), logged in with its certificate and password, which checks its
               own clients
router         no subject of its own router: its certificate serves its listening;
               everything, in the dialling router's configuration (link.json5) only
=============  ===========================================================================

Only the controller may put ``robot/command``; a sensor may put only its own features;
only the operator may query the control queryables (a refused query ends at once with no
reply: the router drops it and finalises the query); liveliness tokens are checked too,
so nobody can forge ``alive/<service>``.  An identity is a user name *and* the common
name of its certificate, both required.  One exception, where Zenoh leaves no choice:
the side that dials is never told the other's user name (a password goes one way), so
the dialling router (``link.json5``) knows the router it dialled by its certificate
alone.  Only that configuration has a subject by certificate alone, and only for the
``router`` certificate, which lives on the host dialled: the router's certificate with
any password gets nothing from its own router (it once got every right, from
``sim/control`` to a forged ``alive/estimatorX``).

This module is pure (no zenoh import): the files are plain JSON, which JSON5 reads.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
from pathlib import Path

from sensorimotor.keys import CONTROL_QUERYABLES, STATE_QUERYABLES

#: The sensors of every scene (a sensor's id is its service's name).
SENSORS = ("camera", "tracker", "force", "ultrasound")
#: Every identity that gets a certificate and a password.
IDENTITIES = (
    "router",
    "link",
    "sim",
    *SENSORS,
    "estimator",
    "controller",
    "recorder",
    "viz",
    "operator",
    "observer",
)

#: Zenoh's ACL message kinds.
_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "reply"]
_ALL = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def _rights(identity: str) -> dict[str, list[str]]:
    """What ``identity`` may send beyond reading: ACL message kind → keys under the
    robot's prefix."""
    if identity == "sim":
        return {
            "put": ["robot/state", "world/state"],
            "declare_queryable": ["sim/jacobian", "sim/control"],
            "liveliness_token": ["alive/sim"],
        }
    if identity in SENSORS:
        own = f"sensors/{identity}"
        return {
            "put": [f"{own}/features"],
            "declare_queryable": [f"{own}/info", f"{own}/control"],
            "liveliness_token": [f"alive/{identity}"],
        }
    if identity == "estimator":
        return {
            "put": ["estimator/jacobian"],
            "declare_queryable": ["estimator/state", "estimator/control"],
            "liveliness_token": ["alive/estimator"],
        }
    if identity == "controller":
        return {
            "put": ["robot/command"],
            "declare_queryable": ["controller/target", "controller/state", "controller/control"],
            "liveliness_token": ["alive/controller"],
        }
    if identity == "recorder":
        # (it reads everything, and asks only the state queryables, as anyone may)
        return {
            "declare_queryable": ["recorder/control"],
            "liveliness_token": ["alive/recorder"],
        }
    if identity == "viz":  # (a viewer: it reads, and asks the state queryables)
        return {"liveliness_token": ["alive/viz"]}
    if identity == "operator":
        # (``sensorimotor up`` runs as the operator and serves up/state)
        return {
            "put": ["controller/target"],
            "query": list(CONTROL_QUERYABLES),
            "declare_queryable": ["up/state"],
        }
    if identity in ("router", "link"):  # a linked router forwards its clients' traffic
        return {message: ["**"] for message in _ALL}
    if identity == "observer":
        return {}
    raise ValueError(f"identity: expected one of {', '.join(IDENTITIES)}, got {identity!r}")


def access_control(robot: str = "*", dials: bool = False) -> dict:
    """The router's ``access_control`` block for keys ``sensorimotor/<robot>/...``
    (``*``: any robot).  ``dials``: the configuration of a router that dials another
    (link.json5), which knows the router it dialled by its certificate alone; a router
    that only listens (router.json5) knows every peer by user name and certificate."""
    prefix = f"sensorimotor/{robot}"
    everything = [f"{prefix}/**"]
    rules = [
        # Whatever the router sends a client it asked for: reads are open, and what a
        # client may *send* is what is checked.
        {"id": "deliver", "messages": _ALL, "flows": ["egress"], "key_exprs": everything},
        {"id": "read", "messages": _READ, "flows": ["ingress"], "key_exprs": everything},
        {
            "id": "ask-state",
            "messages": ["query"],
            "flows": ["ingress"],
            "key_exprs": [f"{prefix}/{k}" for k in STATE_QUERYABLES],
        },
    ]
    subjects, policies = [], []
    for identity in IDENTITIES:
        if identity == "router":
            if not dials:
                continue  # nobody logs in to a router as a router
            # The router dialled: on the side that dialled, its user name is never told
            # (a password goes one way), its certificate is (TLS goes both ways).
            subjects.append({"id": identity, "cert_common_names": [identity]})
        else:
            subjects.append(
                {"id": identity, "usernames": [identity], "cert_common_names": [identity]}
            )
        own = []
        for message, keys in _rights(identity).items():
            rule = f"{identity}-{message}"
            rules.append(
                {
                    "id": rule,
                    "messages": [message],
                    "flows": ["ingress"],
                    "key_exprs": [f"{prefix}/{k}" for k in keys],
                }
            )
            own.append(rule)
        policies.append({"rules": ["deliver", "read", "ask-state", *own], "subjects": [identity]})
    for rule in rules:
        rule["permission"] = "allow"
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _tls(prefix: str, identity: str, sides=("connect",)) -> dict:
    out = {"root_ca_certificate": f"{prefix}/ca.pem", "enable_mtls": True}
    for side in sides:
        out[f"{side}_private_key"] = f"{prefix}/{identity}.key"
        out[f"{side}_certificate"] = f"{prefix}/{identity}.pem"
    return out


def router_config(prefix: str, password: str, robot: str = "*", identity: str = "router") -> dict:
    """A router's Zenoh configuration: TLS with client certificates required, the
    ``users.txt`` dictionary, and :func:`access_control`.  Its listen endpoint is set by
    the router's own settings (``--listen tls/0.0.0.0:7447``).  ``identity``: ``router``
    (router.json5: it listens), or ``link`` (link.json5: a router that also dials
    another host's, ``--connect``, with this certificate and password)."""
    return {
        "mode": "router",
        "transport": {
            "link": {"tls": _tls(prefix, identity, ("listen", "connect"))},
            "auth": {
                "usrpwd": {
                    "user": identity,
                    "password": password,
                    "dictionary_file": f"{prefix}/users.txt",
                }
            },
        },
        "access_control": access_control(robot, dials=identity == "link"),
    }


def client_config(prefix: str, identity: str, password: str) -> dict:
    """One identity's client configuration: its certificate, the CA, its password.  The
    endpoint (``tls/<router>:7447``) is the service's own setting."""
    return {
        "mode": "client",
        "transport": {
            "link": {"tls": _tls(prefix, identity)},
            "auth": {"usrpwd": {"user": identity, "password": password}},
        },
    }


def write(out: Path, prefix: str | None = None, robot: str = "*") -> list[Path]:
    """Write the configurations into ``out`` (new passwords each time); the paths
    written."""
    out = Path(out)
    prefix = str(out.resolve()) if prefix is None else prefix.rstrip("/")
    passwords = {i: secrets.token_urlsafe(24) for i in IDENTITIES}
    files = {"users.txt": "".join(f"{i}:{passwords[i]}\n" for i in IDENTITIES)}
    for i in ("router", "link"):
        files[f"{i}.json5"] = json.dumps(router_config(prefix, passwords[i], robot, i), indent=2)
    for i in IDENTITIES:
        if i not in ("router", "link"):
            files[f"{i}.json5"] = json.dumps(client_config(prefix, i, passwords[i]), indent=2)
    written = []
    for name, text in files.items():
        path = out / name
        path.touch(mode=0o600)  # passwords: the owner's only (root in a container reads it)
        path.chmod(0o600)
        path.write_text(text if text.endswith("\n") else text + "\n")
        written.append(path)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="folder (with the certificates in it)")
    ap.add_argument("--robot", default="*", help="robot id the ACL covers (default: any)")
    ap.add_argument("--prefix", help="where the files are, as the services see them")
    a = ap.parse_args(argv)
    out = Path(a.out)
    missing = [f"{i}.pem" for i in ("ca", *IDENTITIES) if not (out / f"{i}.pem").is_file()]
    if missing:
        print(
            f"sensorimotor.secure: {out}: no {', '.join(missing)} (make-secrets.sh makes them)",
            file=sys.stderr,
        )
        return 2
    for path in write(out, a.prefix, a.robot):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Typed settings: defaults → file → environment → command line, in that order.

Each service declares one dataclass of settings (sections are nested dataclasses).
:func:`load` fills it from

1. the dataclass defaults;
2. a TOML file (``--config`` or ``SENSORIMOTOR_CONFIG``), whose tables are sections;
3. environment variables: ``SENSORIMOTOR_<KEY>`` for a top-level setting, e.g.
   ``SENSORIMOTOR_SCENE=ultrasound`` or ``SENSORIMOTOR_GAIN=0.5``, and
   ``SENSORIMOTOR_<SECTION>_<KEY>`` for a setting in a section, e.g.
   ``SENSORIMOTOR_BUS_CONNECT='["tcp/r:7447"]'`` (values parsed as JSON when they
   parse, else taken as strings).  Every service reads the variables that name its own
   settings; one that names a setting of no service is refused by ``sensorimotor up``
   (:func:`unknown_environment`);
4. explicit overrides, e.g. from argparse, as ``{"bus.robot": "arm1"}``.

An unknown key at any stage is an error that names it; so is a value of the wrong type.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
ENV_PREFIX = "SENSORIMOTOR_"


#: A Zenoh endpoint: ``<protocol>/<address>``, e.g. tcp/127.0.0.1:7447 or
#: unixsock-stream//run/zenoh.sock (optionally with #config after it).
_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/\S+")


@dataclasses.dataclass
class BusSettings:
    """How a service reaches the Zenoh network.

    Attributes
    ----------
    robot : str
        Robot id: every key lives under ``sensorimotor/<robot>/``.
    mode : str
        Zenoh mode: ``client`` (through a router), ``peer`` or ``router``.
    connect : list of str
        Endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``.
    listen : list of str
        Endpoints to listen on (routers and peers).
    connect_timeout : float
        Seconds to keep retrying until the router answers; then the service exits non-zero.
    watchdog : float
        Seconds the service's loop may stall before the process exits with code 3, so
        that a supervisor (Docker's restart policy) restarts it; 0 disables it.
    zenoh_config : str
        A Zenoh JSON5 configuration file (TLS, credentials, access control), read first;
        the settings above are applied on top of it.  Empty: the ``ZENOH_CONFIG``
        environment variable, Zenoh's own, else none.
    stack : str
        Which stack the service belongs to: the sim stamps it on its states, and the
        estimator, the controller and the sensors use only a sim of their own stack
        (:mod:`sensorimotor.logic.simlock`).  ``sensorimotor up`` sets it for every
        service it starts; "": any stack's (the first sim heard).
    """

    robot: str = "robot"
    mode: str = "client"
    connect: list[str] = dataclasses.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = dataclasses.field(default_factory=list)
    connect_timeout: float = 30.0
    watchdog: float = 30.0
    zenoh_config: str = ""
    stack: str = ""

    def __post_init__(self):
        for name in ("connect", "listen"):
            value = getattr(self, name)
            if isinstance(value, str):  # as config.load does: one endpoint is a list of one
                value = [value]
                setattr(self, name, value)
            if not isinstance(value, list | tuple) or not all(
                isinstance(e, str) and _ENDPOINT.fullmatch(e) for e in value
            ):
                raise ValueError(
                    f"bus.{name}: expected a list of endpoints like "
                    f"'tcp/127.0.0.1:7447', got {value!r}"
                )
        check_bounds(self, {"connect_timeout": (0.1, 3600.0)}, "bus.")
        if self.watchdog != 0:  # 0: off; else long enough for a loop's slowest turn
            check_bounds(self, {"watchdog": (1.0, 3600.0)}, "bus.")
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"bus.mode: expected client, peer or router, got {self.mode!r}")
        if len(self.stack) > 64 or any(c in self.stack for c in "/*$?# "):
            raise ValueError(
                f"bus.stack: expected a plain name of at most 64 characters, got {self.stack!r}"
            )
        if not self.robot or "/" in self.robot or any(c in self.robot for c in "*$?#"):
            raise ValueError(
                f"bus.robot: expected a plain name without / * $ ? #, got {self.robot!r}"
            )


def check_bounds(settings, bounds: dict[str, tuple[float, float]], prefix: str = "") -> None:
    """Each setting named in ``bounds`` within its closed range [lo, hi] (None passes):
    settings are checked against explicit bounds, not only their types (a control period
    of 200 s, a watchdog of 1 ms that crash-looped every service, a speed of 1e9 were
    all accepted).  ValueError naming the first one out of range."""
    for name, (lo, hi) in bounds.items():
        v = getattr(settings, name)
        if v is not None and not lo <= v <= hi:  # (NaN fails both)
            raise ValueError(f"{prefix}{name}: expected {lo:g} to {hi:g}, got {v!r}")


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(path: str, value: Any, hint: Any) -> Any:
    """Check (and gently convert) one value against its annotation."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        # None is spelt "none" where a format has no null (TOML, the command line)
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            return None
        return _coerce(path, value, args[0])
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ValueError(f"{path}: expected a table of settings, got {value!r}")
        return value
    if origin is list:
        (item,) = typing.get_args(hint) or (Any,)
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list | tuple):
            raise ValueError(f"{path}: expected a list, got {value!r}")
        return [_coerce(f"{path}[{i}]", v, item) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{path}: expected a table, got {value!r}")
        return dict(value)
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in (
            "1",
            "true",
            "yes",
            "on",
            "0",
            "false",
            "no",
            "off",
        ):
            return value.lower() in ("1", "true", "yes", "on")
        raise ValueError(f"{path}: expected true or false, got {value!r}")
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise ValueError(f"{path}: expected a number, got {value!r}")
        try:
            return float(value)
        except ValueError as exc:
            raise ValueError(f"{path}: expected a number, got {value!r}") from exc
    if hint is int:
        if isinstance(value, bool):
            raise ValueError(f"{path}: expected an integer, got {value!r}")
        try:
            out = int(value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: expected an integer, got {value!r}") from exc
        if isinstance(value, float) and out != value:
            raise ValueError(f"{path}: expected an integer, got {value!r}")
        return out
    if hint is str:
        if not isinstance(value, str | int | float) or isinstance(value, bool):
            raise ValueError(f"{path}: expected a string, got {value!r}")
        return str(value)
    return value


def _merge(cls, base: dict, layer: dict, where: str, prefix: str = "") -> None:
    hints = _hints(cls)
    for key, value in layer.items():
        path = f"{prefix}{key}"
        if key not in hints:
            known = ", ".join(sorted(hints))
            raise ValueError(f"{path}: unknown setting (from {where}); known: {known}")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ValueError(f"{path}: expected a table of settings (from {where})")
            _merge(hint, base.setdefault(key, {}), value, where, f"{path}.")
        else:
            base[key] = _coerce(path, value, hint)


def _section_defaults(cls, key: str) -> dict[str, Any]:
    """The defaults of section ``key`` of ``cls`` as ``cls`` declares them: its field's
    own default (the router's ``bus`` connects nowhere and listens on 7447), not the
    section class's (a client's ``bus``, which dials 7447)."""
    field = {f.name: f for f in dataclasses.fields(cls)}[key]
    if field.default_factory is not dataclasses.MISSING:
        default = field.default_factory()
    elif field.default is not dataclasses.MISSING:
        default = field.default
    else:
        return {}
    return dataclasses.asdict(default)


def _deep(base: dict, over: dict) -> dict:
    """``over`` on ``base``, table by table."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _build(cls: type[T], values: dict, prefix: str = "") -> T:
    kwargs = {}
    for key, hint in _hints(cls).items():
        if key in values:
            if dataclasses.is_dataclass(hint):
                # what is set goes over the section's defaults *as this class declares
                # them*: built from the section class's own, a router given --robot
                # dialled tcp/127.0.0.1:7447 and joined whatever stack held that port
                merged = _deep(_section_defaults(cls, key), values[key])
                kwargs[key] = _build(hint, merged, f"{prefix}{key}.")
            else:
                kwargs[key] = values[key]
    return cls(**kwargs)


def _nest(flat: dict[str, Any]) -> dict:
    out: dict = {}
    for dotted, value in flat.items():
        node = out
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _env_layer(cls, environ) -> dict:
    """SENSORIMOTOR_<SECTION>_<KEY> variables that name a setting of ``cls``."""
    flat: dict[str, Any] = {}

    def walk(c, path: list[str]):
        for key, hint in _hints(c).items():
            if dataclasses.is_dataclass(hint):
                walk(hint, [*path, key])
                continue
            var = ENV_PREFIX + "_".join([*path, key]).upper()
            if var in environ:
                raw = environ[var]
                try:
                    value = json.loads(raw)
                except json.JSONDecodeError:
                    value = raw
                flat[".".join([*path, key])] = value

    walk(cls, [])
    return _nest(flat)


def environment_names(cls) -> dict[str, str]:
    """The environment variable of every setting of ``cls``: name -> dotted setting."""
    out: dict[str, str] = {}

    def walk(c, path: list[str]):
        for key, hint in _hints(c).items():
            if dataclasses.is_dataclass(hint):
                walk(hint, [*path, key])
            else:
                out[ENV_PREFIX + "_".join([*path, key]).upper()] = ".".join([*path, key])

    walk(cls, [])
    return out


def unknown_environment(classes, environ=None) -> list[str]:
    """``SENSORIMOTOR_*`` variables in ``environ`` that name a setting of none of
    ``classes`` (``SENSORIMOTOR_CONFIG``, the file, aside), each with what it may have
    meant: a variable silently ignored is a setting silently not applied."""
    import difflib

    environ = os.environ if environ is None else environ
    # (and SENSORIMOTOR_PORTS, no setting: the range of ports a local test stack draws
    # from, tests.harness.free_port)
    known = {ENV_PREFIX + "CONFIG", LOG_LEVEL, ENV_PREFIX + "PORTS"}
    for cls in classes:
        known |= set(environment_names(cls))
    out = []
    for var in sorted(v for v in environ if v.startswith(ENV_PREFIX) and v not in known):
        # SENSORIMOTOR_CONTROLLER_GAIN: the known variable it ends with, else a near one
        near = [k for k in sorted(known) if var.endswith("_" + k[len(ENV_PREFIX) :])]
        near = near or difflib.get_close_matches(var, sorted(known), n=1)
        hint = f"; did you mean {near[0]}?" if near else ""
        out.append(f"{var}: names no setting of these services{hint}")
    return out


def service_arguments(description: str, scenes=None):
    """An argparse parser with what every service takes: --config, --scene, --robot,
    --connect and --zenoh-config (overrides: ``bus_overrides(args)``)."""
    import argparse

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--config", help="TOML settings file")
    if scenes is not None:
        ap.add_argument("--scene", choices=sorted(scenes))
    ap.add_argument("--robot", help="robot id")
    ap.add_argument("--connect", action="append", help="router endpoint (repeatable)")
    zenoh_config_argument(ap)
    log_level_argument(ap)
    return ap


#: The environment variable with every service's log level (``sensorimotor up
#: --log-level`` sets it for the services it starts).
LOG_LEVEL = ENV_PREFIX + "LOG_LEVEL"
LOG_LEVELS = ("debug", "info", "warning", "error")


def log_level(value: str | None = None, environ=None) -> int:
    """A log level (``logging.INFO``...) from ``value``, else ``$SENSORIMOTOR_LOG_LEVEL``,
    else info; ValueError naming where a bad one came from."""
    import logging

    where = "--log-level"
    if value is None:
        where, value = LOG_LEVEL, (os.environ if environ is None else environ).get(LOG_LEVEL)
    if value is None:
        return logging.INFO
    if str(value).lower() not in LOG_LEVELS:
        raise ValueError(f"{where}: expected one of {', '.join(LOG_LEVELS)}, got {value!r}")
    return getattr(logging, str(value).upper())


def log_level_argument(ap) -> None:
    """``--log-level``: sets the root logger's level as it is parsed."""
    import argparse
    import logging

    class _Level(argparse.Action):
        def __call__(self, parser, namespace, value, option_string=None):
            logging.getLogger().setLevel(log_level(value))
            setattr(namespace, self.dest, value)

    ap.add_argument(
        "--log-level",
        action=_Level,
        choices=LOG_LEVELS,
        help=f"debug, info (default), warning or error (default: ${LOG_LEVEL})",
    )


def zenoh_config_argument(ap) -> None:
    """``--zenoh-config FILE``, for every service and bus command."""
    ap.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh JSON5 config (TLS, credentials) read first (default: $ZENOH_CONFIG), "
        "e.g. deploy/secure/secrets/operator.json5",
    )


def name_value_argument(ap, flag: str, help: str) -> None:
    """A repeatable ``--flag NAME=VALUE`` argument (read it with :func:`name_values`)."""
    ap.add_argument(flag, action="append", default=[], metavar="NAME=VALUE", help=help)


def name_values(flag: str, items: list[str], value_of) -> dict[str, Any]:
    """``NAME=VALUE`` arguments (``--param stiffness=3``) to a dict, each value through
    ``value_of``; ValueError naming the flag and the item otherwise."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"{flag}: expected NAME=VALUE, got {item!r}")
        try:
            out[name] = value_of(value)
        except ValueError as exc:
            raise ValueError(f"{flag} {name}: {exc}") from exc
    return out


def number_or_none(text: str) -> float | str:
    """A command-line number, or ``none`` (the one spelling of "off", e.g. ``--limit
    none``), kept as the word: :func:`load` ignores None overrides, and turns the word
    into None for a setting that may be None.  argparse shows a ValueError as a usage
    error."""
    if text.strip().lower() in ("none", "null"):
        return "none"
    return float(text)


def float_list(flag: str, text: str) -> list[float]:
    """``1.5,-2,0.3`` (a command-line value) to floats; ValueError naming the flag."""
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{flag}: expected numbers separated by commas, got {text!r}") from None


def bus_overrides(args) -> dict[str, Any]:
    """The overrides of :func:`service_arguments`' common arguments."""
    out = {
        "bus.robot": args.robot,
        "bus.connect": args.connect,
        "bus.zenoh_config": getattr(args, "zenoh_config", None),
    }
    if hasattr(args, "scene"):
        out["scene"] = args.scene
    return out


#: The services whose names, as tables of a TOML file, make it a shared file (below).
SERVICES = (
    "router",
    "sim",
    "estimator",
    "controller",
    "camera",
    "tracker",
    "force",
    "ultrasound",
    "recorder",
    "viz",
)
#: The one table of a shared file that every service reads.
SHARED_TABLES = ("bus",)


def file_layer(data: dict, service: str | None, where: str) -> dict:
    """What a TOML file's tables say to ``service``.

    A file with no table named after a service is one service's file: all of it is that
    service's settings (an unknown key is an error, as everywhere).  A file with one is
    *shared* (``SENSORIMOTOR_CONFIG`` for a whole stack): each service reads ``[bus]``
    and its own table (``[controller]``, ``[sim]``...), and only those; anything else at
    its top level is an error for every service, since no one service could tell a
    typo from another's setting.  (A shared file with ``gain = 0.5`` at its top level
    once stopped the router: "gain: unknown setting".)
    """
    shared = [k for k in data if k in SERVICES and isinstance(data[k], dict)]
    if not shared:
        return data
    stray = sorted(k for k in data if k not in SERVICES and k not in SHARED_TABLES)
    if stray:
        raise ValueError(
            f"{stray[0]}: in a shared file (it has [{shared[0]}]), every setting goes under "
            f"[bus] or its service's table ({', '.join(SERVICES)}) (from {where})"
        )
    out = {k: data[k] for k in SHARED_TABLES if k in data}
    own = data.get(service, {}) if service else {}
    if not isinstance(own, dict):
        raise ValueError(f"{service}: expected a table of settings (from {where})")
    return _deep(out, own)


def read_file(file: str | os.PathLike) -> dict:
    """A TOML settings file; ValueError naming it when it is missing or not TOML."""
    path = Path(file)
    try:
        text = path.read_text()
    except FileNotFoundError as exc:
        raise ValueError(f"config: no such file {path}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"config: cannot read {path}: {exc}") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config: {path} is not valid TOML: {exc}") from exc


def load(
    cls: type[T],
    file: str | os.PathLike | None = None,
    overrides: dict[str, Any] | None = None,
    environ=None,
    service: str | None = None,
) -> T:
    """Build settings of type ``cls`` from defaults, a TOML file, the environment and
    ``overrides`` (dotted keys; ``None`` values are ignored).  ``service``: the name
    whose table of a shared file is read (:func:`file_layer`)."""
    environ = os.environ if environ is None else environ
    values: dict = {}
    file = file or environ.get(ENV_PREFIX + "CONFIG")
    if file:
        _merge(cls, values, file_layer(read_file(file), service, str(file)), str(file))
    _merge(cls, values, _env_layer(cls, environ), "the environment")
    if overrides:
        _merge(
            cls,
            values,
            _nest({k: v for k, v in overrides.items() if v is not None}),
            "the command line",
        )
    return _build(cls, values)


def as_dict(settings) -> dict[str, Any]:
    """Settings as a plain dict (for a service's state reply and logs)."""
    return dataclasses.asdict(settings)

"""The one way a service process is started: ``python -m services.<name>.main``, by
``sensorimotor up``, the test stacks (``tests.harness.LocalStack``)
and the benches alike.

From a checkout (``services/`` beside ``shared/``) the process runs there, with the
checkout and ``shared/`` ahead of any ``PYTHONPATH`` it inherits, so that it runs this
checkout's code and not some installed copy; an installed package has ``services``
importable on its own, and the environment is passed as it is.  Output is unbuffered,
so that a line shows when it is printed.  The service is named, never imported: the
library does not depend on its shells.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

#: The repository root when run from a checkout (services/ beside shared/), else None.
_ROOT = Path(__file__).resolve().parents[3]
CHECKOUT = _ROOT if (_ROOT / "services").is_dir() and (_ROOT / "shared").is_dir() else None


def service_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment a service process gets: ``env`` (default this process's) with
    the checkout on ``PYTHONPATH`` (see above) and ``PYTHONUNBUFFERED`` set."""
    out = dict(os.environ if env is None else env)
    if CHECKOUT is not None:
        paths = [str(CHECKOUT), str(CHECKOUT / "shared"), out.get("PYTHONPATH", "")]
        out["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)
    out.setdefault("PYTHONUNBUFFERED", "1")
    return out


def launch(
    service: str,
    args: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    **popen,
) -> subprocess.Popen:
    """Start service ``service`` with command-line ``args``; ``env``: its environment
    before :func:`service_env` (default this process's); ``popen``: the rest of
    :class:`subprocess.Popen`'s arguments (output, session, ``preexec_fn``)."""
    if not service.isidentifier():
        raise ValueError(f"service: expected a service's name (services/<name>), got {service!r}")
    return subprocess.Popen(
        [sys.executable, "-m", f"services.{service}.main", *args],
        cwd=CHECKOUT,
        env=service_env(env),
        **popen,
    )

"""A persisted file on trial: what a service restores at start (the estimator's
snapshot, the controller's targets) is marked while the service first runs with it, so
that one that crashes the service is moved aside at the next start, on the first crash,
not the fifth (a crafted snapshot once crash-looped the estimator five times, and the
file was never moved aside: restoring it succeeded, and each publish after failed).

    trial = Probation(path)
    restored, why = trial.restore(lambda: service.restore(load_state(path)))
    ...                            # from the service's loop: trusted after TRIAL seconds
    trial.tick()
    trial.passed()                 # or when it stops in order
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from sensorimotor.messages import INPUT_ERRORS


class Probation:
    """The marker ``<path>.loading`` beside a file being restored."""

    #: Seconds a service must run on what it restored before the file is trusted.
    TRIAL = 5.0

    def __init__(self, path: str | os.PathLike, clock=time.monotonic):
        self.path = Path(path)
        self.marker = self.path.with_name(self.path.name + ".loading")
        self.clock = clock
        self._since: float | None = None

    @property
    def on_trial(self) -> bool:
        """Whether the file restored by this start is not trusted yet."""
        return self._since is not None

    def failed_before(self) -> bool:
        """Whether the last start that restored this file ended before trusting it."""
        return self.marker.exists()

    def begin(self) -> None:
        try:
            self.marker.write_text(str(os.getpid()))
        except OSError:
            return  # a folder it cannot write: nothing to keep, nothing to trust
        self._since = self.clock()

    def tick(self) -> None:
        """From the service's loop: the file is trusted once ``TRIAL`` seconds passed."""
        if self._since is not None and self.clock() - self._since >= self.TRIAL:
            self.passed()

    def passed(self) -> None:
        self._since = None
        self.marker.unlink(missing_ok=True)

    def restore(self, read: Callable[[], None]) -> tuple[bool, str | None]:
        """Restore the file on trial, ``read()`` taking it in: (whether it was restored,
        why not when it was moved aside).  It is moved aside, not read, when the last
        start that restored it did not survive; and when ``read`` refuses it (OSError or
        a bad input).  No file: (False, None)."""
        if not self.path.exists():
            self.passed()  # (a marker without its file: nothing to try)
            return False, None
        if self.failed_before():
            # whatever the cause, not again (a crafted snapshot crash-looped the
            # estimator five times)
            self.passed()
            aside = move_aside(self.path)
            return False, f"the last start that restored it did not survive; moved to {aside}"
        self.begin()
        try:
            read()
        except (OSError, *INPUT_ERRORS) as exc:
            self.passed()
            aside = move_aside(self.path)
            return False, f"not restored ({type(exc).__name__}: {str(exc)[:200]}); moved to {aside}"
        return True, None


def move_aside(path: str | os.PathLike) -> str | None:
    """Rename ``path`` to ``<path>.bad-<time>``, so that it is neither lost nor read again;
    the new name, or None if it cannot be moved."""
    aside = f"{path}.bad-{time.strftime('%Y%m%dT%H%M%S')}"
    try:
        os.replace(path, aside)
    except OSError:
        return None
    return aside

"""Which sim a consumer follows: one boot id, of any number of sims on the bus.

Each sim draws a boot id when it starts and stamps it on its robot and world states;
sensors copy it onto the features they measure, the estimator onto its Jacobian, the
controller onto its commands.  Two stacks whose routers meet (a router that dialled
another's port, a client pointed at the wrong one) then still do not mix: the estimator
and the controller each lock onto one sim and refuse what belongs to another, and a sim
refuses commands meant for another.  (With the same robot id on one bus, one controller
once drove the other's beam: ∂κ/∂px came out at +84 against a truth of −253, and the
loop diverged into a workspace bound.)

Which sim is "its own" is the stack's to say: a stack id (``bus.stack``, which
``sensorimotor up`` sets for every service it starts) stamped on the sim's states
beside its boot.  A consumer with a stack id follows only a sim of that stack; one
without follows the first sim it hears.  (Two stacks bridged by a router told to
connect to the other's: without the stack id, the second stack's estimator and
controller followed the first stack's sim, heard first, and the second loop went stale.)

The lock passes to a new boot when its sim has gone: its liveliness token went
(:meth:`SimLock.gone`), or it has been silent for ``handover`` seconds, as a sim
restarted under compose or ``sensorimotor up`` is.  A message that names no boot (an
older producer) is taken only while no boot is locked, or, for features, as the one
thing such a sensor can say.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Verdict:
    """What to do with one robot state: ``use`` it; ``new``: it is the first of a new
    sim (what was learnt of the last one's motion no longer pairs); ``first``: the
    first refusal of this boot (log it once)."""

    use: bool
    new: bool = False
    first: bool = False


class ForeignSim(ValueError):  # noqa: N818 (a refusal, counted as a rejected input)
    """A message of a sim other than the one followed."""

    def __init__(self, what: str, boot: str | None, locked: str | None, first: bool):
        super().__init__(f"boot: {what} of sim {boot!r}, not of the sim followed ({locked!r})")
        self.first = first


class SimLock:
    """The one sim a consumer follows.

    Parameters
    ----------
    handover : float
        Seconds of the followed sim's silence after which another sim's state takes
        over (a restarted sim has a new boot id).
    clock : callable
        Seconds, monotonic.
    stack : str
        The stack followed ("": any); a sim of another stack is refused.
    """

    #: Foreign boots named in :meth:`report` (more are counted together): a flood of
    #: made-up ids must not grow the consumer.
    NAMED = 8

    def __init__(self, handover: float = 3.0, clock=time.monotonic, stack: str = ""):
        if not handover > 0:
            raise ValueError(f"handover: expected a positive number of seconds, got {handover!r}")
        self.handover, self.clock = float(handover), clock
        self.stack = stack  # "": any stack's sim
        self.boot: str | None = None
        self._heard = float("-inf")
        self.refused: dict[str, int] = {}  # foreign boot -> messages refused
        self.others = 0  # refused from boots past the NAMED
        self.handovers = 0

    def state(self, boot: str | None, stack: str | None = None) -> Verdict:
        """A robot state of sim ``boot`` of stack ``stack``: whether to use it."""
        now = self.clock()
        if self.stack and stack != self.stack:  # another stack's sim, whatever its boot
            return Verdict(False, first=self._count(boot or "?"))
        if boot == self.boot:
            self._heard = now
            return Verdict(True)
        if boot is None:  # an older sim, while another's id is followed
            return Verdict(False, first=self._count("?"))
        if self.boot is None or now - self._heard > self.handover:
            new = self.boot is not None
            self.handovers += new
            self.boot, self._heard = boot, now
            return Verdict(True, new=new)
        return Verdict(False, first=self._count(boot))

    def check(self, what: str, boot: str | None) -> None:
        """Features, a Jacobian or a command stamped with ``boot``: ForeignSim unless it
        is the followed sim's (or says none, or none is followed yet)."""
        if boot is None or self.boot is None or boot == self.boot:
            return
        raise ForeignSim(what, boot, self.boot, self._count(boot))

    def gone(self) -> None:
        """The followed sim's liveliness token went: the next sim is taken at once."""
        self._heard = float("-inf")

    def _count(self, boot: str) -> bool:
        """Count a refusal; whether it is the first of ``boot``."""
        if boot in self.refused:
            self.refused[boot] += 1
            return False
        if len(self.refused) >= self.NAMED:
            self.others += 1
            return False
        self.refused[boot] = 1
        return True

    def report(self) -> dict:
        return {
            "stack": self.stack,
            "boot": self.boot,
            "refused": dict(self.refused),
            "refused_others": self.others,
            "handovers": self.handovers,
        }

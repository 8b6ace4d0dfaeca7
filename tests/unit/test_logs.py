"""Logs a flood cannot fill: a repeated event is logged once, then summarised per window."""

from __future__ import annotations

import logging

from sensorimotor.transport.bus import SummaryLog


def test_a_repeated_line_is_logged_once_then_counted_per_window(caplog):
    now = [0.0]
    log = SummaryLog(logging.getLogger("test.summary"), window=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.INFO, logger="test.summary"):
        for k in range(80):  # 8 a second for 10 s, as the sim clipped while converged
            now[0] = k / 8
            log.event("command clipped: step")
        log.event("command clipped: workspace")  # another text: logged at once
        now[0] = 10.0
        log.flush()
        now[0] = 15.0
        log.event("command clipped: step")  # a new window: the first is logged again
        log.flush()  # (the window has not ended: nothing more)
    assert [r.getMessage() for r in caplog.records] == [
        "command clipped: step",
        "command clipped: workspace",
        "command clipped: step ×80 in the last 10 s",
        "command clipped: step",
    ]

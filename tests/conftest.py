"""Shared fixtures: unique loopback ports and real Zenoh sessions, scouting off."""

from __future__ import annotations

import os

# Headless rendering; MuJoCo reads this when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from sensorimotor.transport.local import client_config, free_port

__all__ = ["client_config", "free_port"]


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    """Keep each phase's report on the item (``item.rep_call``), for fixtures that add
    what they know to a failure."""
    rep = yield
    setattr(item, f"rep_{rep.when}", rep)
    return rep


@pytest.fixture
def port() -> int:
    return free_port()

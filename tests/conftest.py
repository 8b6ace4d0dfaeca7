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


@pytest.fixture(scope="session", autouse=True)
def _state_home(tmp_path_factory):
    """``sensorimotor up`` keeps what a stack learnt under $XDG_STATE_HOME: the tests'
    stacks keep it in a folder of the run's own, never in the user's home."""
    old = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("state"))
    yield
    if old is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = old


@pytest.fixture
def port() -> int:
    return free_port()

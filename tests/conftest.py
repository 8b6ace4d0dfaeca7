"""Shared fixtures: unique loopback ports and real Zenoh sessions, scouting off."""

from __future__ import annotations

import os

# Headless rendering; MuJoCo reads this when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from sensorimotor.transport.local import client_config, free_port

__all__ = ["client_config", "free_port"]


@pytest.fixture
def port() -> int:
    return free_port()

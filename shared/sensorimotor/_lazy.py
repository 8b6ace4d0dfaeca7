"""MuJoCo, imported at its first use: the controller and the estimator read the scenes'
facts (class attributes: names, boxes, priors, feature sets) and never step one, and
``import mujoco`` was a fifth of their start (about 0.1 of 0.47 CPU s, for every
service process a stack or a test starts).  Each attribute, once looked up, is kept on the
proxy, so a hot loop pays the lookup once.

    from sensorimotor._lazy import mujoco      # instead of: import mujoco
"""

from __future__ import annotations

import importlib
from typing import Any


class _Lazy:
    def __init__(self, name: str):
        self.__name = name

    def __getattr__(self, attr: str) -> Any:  # (only for what is not kept yet)
        value = getattr(importlib.import_module(self.__name), attr)
        setattr(self, attr, value)
        return value

    def __repr__(self) -> str:
        return f"<lazy module {self.__name!r}>"


mujoco: Any = _Lazy("mujoco")

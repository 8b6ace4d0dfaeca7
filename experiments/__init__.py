"""Every claim of the paper, reproduced on the project's own scenes (``python -m experiments``).

One module per claim (``claimNN_*.py``), each with a ``run(ctx)`` that measures, draws its
figure and returns a :class:`~experiments._common.Result`; :mod:`experiments.__main__`
runs them and :mod:`experiments.page` renders ``docs/results.md`` from their JSON.
"""

import os

# Headless rendering on the CPU (Mesa's EGL), chosen before anything imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")

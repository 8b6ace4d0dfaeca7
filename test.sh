#!/usr/bin/env bash
# Install everything the tests need into ./.venv, lint, and run the test suite.
#   ./test.sh                   # unit, integration and system (docker compose) tests
#   ./test.sh -m "not system"   # any pytest arguments pass through
#   ./test.sh -m system         # the system tests alone
#   ./test.sh -m "not slow"     # the fast lane, for the edit-test loop (under 90 s)
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}

if [ ! -x .venv/bin/python ]; then
  if ! "$PY" -m venv .venv 2>/dev/null; then
    # Debian's python3 splits venv out; install it when we may.
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
      apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
      rm -rf .venv && "$PY" -m venv .venv
    else
      echo "test.sh: '$PY -m venv' failed; install python3-venv" >&2
      exit 1
    fi
  fi
fi
# Headless rendering for the camera: EGL from Debian's Mesa (MUJOCO_GL=egl).
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test.sh: installing Mesa's EGL for headless rendering" >&2
    apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 >/dev/null
  else
    echo "test.sh: warning: Mesa's EGL is missing (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0)" >&2
  fi
fi
export MUJOCO_GL=${MUJOCO_GL:-egl}
# The secure profile's tests make certificates (deploy/secure/make-secrets.sh).
if ! command -v openssl >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test.sh: installing openssl for the secure profile's certificates" >&2
    apt-get update -qq && apt-get install -y -qq openssl >/dev/null
  else
    echo "test.sh: warning: openssl is missing: the secure profile's tests will fail" >&2
  fi
fi

echo "test.sh: installing the package and its test dependencies into .venv" >&2
# The locked versions (deploy/requirements.lock), as the images have them.
.venv/bin/python -m pip install -q --disable-pip-version-check \
  -c deploy/requirements.lock -e '.[test]'

# The system tests run the stack under docker compose: build its images offline first
# (cached after the first run).  Without a Docker engine they are skipped, and say so.
if command -v docker >/dev/null && docker info >/dev/null 2>&1; then
  echo "test.sh: building the images offline (deploy/offline-images.sh)" >&2
  PYTHON=.venv/bin/python deploy/offline-images.sh
else
  echo "test.sh: no Docker engine: the system tests will be skipped" >&2
fi

echo "test.sh: ruff" >&2
.venv/bin/ruff check .
.venv/bin/ruff format --check .

# In parallel: pytest-xdist workers, each with its own block of ports (tests/conftest.py);
# tests sharing a module's stack stay on one worker (--dist loadgroup).  A worker a core:
# a stack keeps about one core busy (its processes' start-up, its realtime loops, the
# camera's CPU rendering), and at twice as many workers the cameras fell behind their
# rates and realtime tests failed (2 of 4 clean-clone runs).  Arguments after these win:
# ./test.sh -n 0 runs in this process alone.
WORKERS=${SENSORIMOTOR_TEST_WORKERS:-$(nproc)}
echo "test.sh: pytest, $WORKERS workers" >&2
exec .venv/bin/python -m pytest -n "$WORKERS" --dist loadgroup "$@"

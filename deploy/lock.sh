#!/usr/bin/env bash
# Regenerate deploy/requirements.lock from pyproject.toml's loose ranges, with pip-tools
# (pip-compile) in a throwaway venv.  The lock pins every package the images and the test
# venv install: deploy/offline-images.sh fills the wheelhouse from it, deploy/Dockerfile
# installs from it, ./test.sh constrains the test venv by it.
#
#   deploy/lock.sh            # after changing the dependencies in pyproject.toml
#
# pip-compile goes through pip, so this machine's pip configuration (its index, mirrors,
# certificates) applies; none of it is written into the lock.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
VENV=$(mktemp -d)
trap 'rm -rf "$VENV"' EXIT
"$PYTHON" -m venv "$VENV"
"$VENV/bin/pip" install -q pip-tools
"$VENV/bin/pip-compile" -q --strip-extras --no-emit-index-url --no-emit-trusted-host \
  --no-emit-find-links --output-file deploy/requirements.lock pyproject.toml
echo "lock: wrote deploy/requirements.lock ($(grep -c '==' deploy/requirements.lock) pins)" >&2

#!/usr/bin/env bash
# Build the images `docker compose up` needs on a machine with no container registry.
#
#   deploy/offline-images.sh            # base image (once), wheelhouse (once), app image
#   deploy/offline-images.sh --rebuild  # everything again
#
# 1. A base image equivalent to python:3.11-slim, from Debian's packages: mmdebstrap (or
#    debootstrap) of Debian bookworm with Python 3.11, venv and Mesa's EGL for headless
#    rendering, then `docker import`.  The apt mirror is the one this machine's own apt
#    sources name (/etc/apt/sources.list{,.d}); no host is written here.
# 2. A wheelhouse, deploy/wheelhouse, from `pip wheel` on the host of exactly the versions
#    pinned in deploy/requirements.lock (its pip configuration, index and mirrors apply),
#    so that the image build needs no network and is reproducible.
# 3. The sensorimotor image, deploy/Dockerfile with BASE_IMAGE set to that base.
#
# A user with a registry needs none of this: `docker compose build` starts from
# python:3.11-slim.  Env: BASE_TAG (sensorimotor-base:bookworm), IMAGE (sensorimotor:latest),
# SUITE (bookworm), PYTHON (python3: the host Python whose pip fills the wheelhouse).
set -euo pipefail
cd "$(dirname "$0")/.."
BASE_TAG=${BASE_TAG:-sensorimotor-base:bookworm}
IMAGE=${IMAGE:-sensorimotor:latest}
SUITE=${SUITE:-bookworm}
WHEELS=deploy/wheelhouse
PYTHON=${PYTHON:-python3}  # with pip, for the wheelhouse
REBUILD=0
[ "${1:-}" = "--rebuild" ] && REBUILD=1
say() { echo "offline-images: $*" >&2; }

# The first URI this machine's apt uses for "$1" (a suite), from deb822 .sources files or
# one-line sources.list entries.
apt_mirror() {
  local suite=$1 f
  for f in /etc/apt/sources.list.d/*.sources; do
    [ -f "$f" ] || continue
    awk -v suite="$suite" '
      /^[[:space:]]*$/ { if (uri && ok) { print uri; exit } uri=""; ok=0; next }
      /^URIs:/   { uri=$2 }
      /^Suites:/ { for (i = 2; i <= NF; i++) if ($i == suite) ok=1 }
      END { if (uri && ok) print uri }' "$f" | head -n1
  done | head -n1
  for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
    [ -f "$f" ] || continue
    awk -v suite="$suite" '$1 == "deb" && $3 == suite { print $2; exit }' "$f"
  done | head -n1
}

need() {  # install Debian packages when a command is missing (root only)
  local cmd=$1; shift
  command -v "$cmd" >/dev/null && return 0
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing $*"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
  else
    say "needs $cmd (apt-get install $*)"; exit 1
  fi
}

have_image() { docker image inspect "$1" >/dev/null 2>&1; }

# ------------------------------------------------------------------ 1. base
PACKAGES=python3,python3-venv,python-is-python3,ca-certificates,libegl1,libegl-mesa0,libgl1-mesa-dri,libgl1,libopengl0
if [ $REBUILD = 1 ] || ! have_image "$BASE_TAG"; then
  MIRROR=$(apt_mirror "$SUITE" | head -n1)
  SECURITY=$(apt_mirror "$SUITE-security" | head -n1)
  [ -n "$MIRROR" ] || { say "no apt source for $SUITE in /etc/apt; set one up first"; exit 1; }
  say "base image $BASE_TAG from Debian $SUITE at $MIRROR"
  ROOTFS=$(mktemp -d)
  trap 'rm -rf "$ROOTFS"' EXIT
  if command -v mmdebstrap >/dev/null || need mmdebstrap mmdebstrap; then
    SOURCES=("deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main")
    [ -n "$SECURITY" ] && SOURCES+=("deb $SECURITY $SUITE-security main")
    mmdebstrap --variant=apt --include="$PACKAGES" \
      --customize-hook='chroot "$1" python3 -m venv /opt/venv' \
      --customize-hook='rm -rf "$1"/var/lib/apt/lists/* "$1"/var/cache/apt/*.bin' \
      "$SUITE" "$ROOTFS/rootfs.tar" "${SOURCES[@]}"
  fi
  docker import \
    --change 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' \
    "$ROOTFS/rootfs.tar" "$BASE_TAG" >/dev/null
  rm -rf "$ROOTFS"
  trap - EXIT
  say "built $BASE_TAG"
else
  say "base image $BASE_TAG exists (--rebuild to redo it)"
fi

# ------------------------------------------------------------- 2. wheelhouse
mkdir -p "$WHEELS"
LOCK=deploy/requirements.lock
REQS=$(sha256sum "$LOCK" | cut -d' ' -f1)
STAMP="$WHEELS/.requirements"
if [ $REBUILD = 1 ] || [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$REQS" ]; then
  say "wheelhouse $WHEELS from $LOCK (pip wheel, with this machine's pip configuration)"
  "$PYTHON" -m pip wheel --quiet --no-deps --wheel-dir "$WHEELS" -r "$LOCK"
  echo "$REQS" > "$STAMP"
else
  say "wheelhouse up to date ($(ls "$WHEELS"/*.whl | wc -l) wheels)"
fi

# ---------------------------------------------------------------- 3. image
say "image $IMAGE from deploy/Dockerfile on $BASE_TAG (offline)"
docker build --network none -f deploy/Dockerfile --build-arg BASE_IMAGE="$BASE_TAG" -t "$IMAGE" . >&2
say "done: $IMAGE"

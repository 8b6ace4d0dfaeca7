#!/usr/bin/env bash
# The secure profile's secrets: a CA, a certificate and a password per identity, and the
# Zenoh configurations that use them (router with TLS, client certificates, user names
# and passwords, and the access-control list of shared/sensorimotor/secure.py).
#
#   deploy/secure/make-secrets.sh [OUT] [--host NAME]... [--robot ID]
#
# OUT defaults to deploy/secure/secrets (git-ignored).  It writes there:
#   ca.pem, ca.key                 the CA (keep ca.key off the robot)
#   <identity>.pem, <identity>.key one per identity: router link sim camera tracker force
#                                  ultrasound estimator controller recorder viz operator observer
#   users.txt, router.json5        the router's dictionary and configuration
#   link.json5                     a router that dials another host's (multi-host: the
#                                  compute host's), as the identity "link"
#   <identity>.json5               each client's configuration (its password inside)
#   docker/*.json5                 the same, naming the files under /run/secrets
# --host adds a name the router is reached by to its certificate (a multi-host deploy:
# the robot host's name as the compute host dials it); router, localhost and 127.0.0.1
# are always in it.  Run it again to rotate everything.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
out="$here/secrets"
hosts=(router localhost)
robot='*'
while [ $# -gt 0 ]; do
  case "$1" in
    --host) hosts+=("$2"); shift 2 ;;
    --robot) robot="$2"; shift 2 ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    -*) echo "make-secrets.sh: unknown option $1" >&2; exit 2 ;;
    *) out="$1"; shift ;;
  esac
done
command -v openssl >/dev/null || { echo "make-secrets.sh: openssl is needed (apt-get install openssl)" >&2; exit 1; }
mkdir -p "$out/docker"
chmod 700 "$out"
cd "$out"
umask 077
days=825
identities=$(PYTHONPATH="$root/shared" python3 -c 'from sensorimotor.secure import IDENTITIES; print(" ".join(IDENTITIES))')

echo "CA: $out/ca.pem"
# ECDSA P-256 keys (rustls, under Zenoh's TLS, takes them): 0.9 s for the set, where RSA
# (3072 for the CA, 2048 for each identity) took 4.4 s of CPU, and smaller handshakes.
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -sha256 -nodes -days "$days" \
  -keyout ca.key -out ca.pem -subj "/CN=sensorimotor CA" 2>/dev/null
for id in $identities; do
  san="DNS:$id"
  if [ "$id" = router ] || [ "$id" = link ]; then  # (both serve their host's clients)
    san="IP:127.0.0.1"
    for h in "${hosts[@]}"; do
      if [[ "$h" =~ ^[0-9.]+$ ]]; then san="$san,IP:$h"; else san="$san,DNS:$h"; fi
    done
  fi
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -sha256 -nodes -keyout "$id.key" -out "$id.csr" \
    -subj "/CN=$id" 2>/dev/null
  printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$san" > "$id.ext"
  openssl x509 -req -sha256 -days "$days" -in "$id.csr" -CA ca.pem -CAkey ca.key \
    -CAcreateserial -out "$id.pem" -extfile "$id.ext" 2>/dev/null
  rm -f "$id.csr" "$id.ext"
  echo "certificate: $id ($san)"
done
rm -f ca.srl
# One set of passwords, written twice: paths on this host, and under /run/secrets.
PYTHONPATH="$root/shared" python3 -m sensorimotor.secure "$out" --robot "$robot"
PYTHONPATH="$root/shared" python3 - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1]).resolve()
for f in out.glob("*.json5"):
    (out / "docker" / f.name).write_text(f.read_text().replace(str(out), "/run/secrets"))
    (out / "docker" / f.name).chmod(0o600)
PY
echo "done: $out (rerun to rotate; the router and every service must be restarted)"

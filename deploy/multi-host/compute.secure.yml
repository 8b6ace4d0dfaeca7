# The compute host over TLS: its router dials the robot host's as the "link" identity
# (its own certificate and password: the robot host's router knows it by both, and the
# router certificate, which stays on the robot host, gets nothing from its own router),
# and its own services log in to it as themselves.
#
#   ROBOT_ROUTER=tls/robot-host:7447 docker compose -f deploy/multi-host/compute.yml \
#       -f deploy/multi-host/compute.secure.yml up -d
#   sensorimotor status --router tls/localhost:7448 \
#       --zenoh-config deploy/secure/secrets/operator.json5

x-secure: &secure
  SENSORIMOTOR_BUS_CONNECT: '["tls/router:7447"]'

services:
  router:
    command: ["python", "-m", "services.router.main", "--listen", "tls/0.0.0.0:7447",
              "--connect", "${ROBOT_ROUTER:?set ROBOT_ROUTER=tls/<robot host>:<port>}",
              "--zenoh-config", "/run/secrets/link.json5"]
    secrets: [ca.pem, link.pem, link.key, link.json5, users.txt,
              observer.pem, observer.key, observer.json5]
    healthcheck:
      test: ["CMD", "env", "SENSORIMOTOR_BUS_CONNECT=[\"tls/localhost:7447\"]",
             "ZENOH_CONFIG=/run/secrets/observer.json5",
             "python", "-m", "sensorimotor.transport.health", "router"]
  estimator:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/estimator.json5}
    secrets: [ca.pem, estimator.pem, estimator.key, estimator.json5]
  controller:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/controller.json5}
    secrets: [ca.pem, controller.pem, controller.key, controller.json5]

secrets:
  ca.pem: {file: "${SECRETS:-../secure/secrets}/ca.pem"}
  users.txt: {file: "${SECRETS:-../secure/secrets}/users.txt"}
  link.json5: {file: "${SECRETS:-../secure/secrets}/docker/link.json5"}
  link.pem: {file: "${SECRETS:-../secure/secrets}/link.pem"}
  link.key: {file: "${SECRETS:-../secure/secrets}/link.key"}
  estimator.json5: {file: "${SECRETS:-../secure/secrets}/docker/estimator.json5"}
  estimator.pem: {file: "${SECRETS:-../secure/secrets}/estimator.pem"}
  estimator.key: {file: "${SECRETS:-../secure/secrets}/estimator.key"}
  controller.json5: {file: "${SECRETS:-../secure/secrets}/docker/controller.json5"}
  controller.pem: {file: "${SECRETS:-../secure/secrets}/controller.pem"}
  controller.key: {file: "${SECRETS:-../secure/secrets}/controller.key"}
  observer.json5: {file: "${SECRETS:-../secure/secrets}/docker/observer.json5"}
  observer.pem: {file: "${SECRETS:-../secure/secrets}/observer.pem"}
  observer.key: {file: "${SECRETS:-../secure/secrets}/observer.key"}

# The robot host over TLS, with passwords and access control (deploy/secure/):
#
#   deploy/secure/make-secrets.sh --host robot-host        # the name the compute host dials
#   ROUTER_BIND=0.0.0.0 docker compose -f deploy/multi-host/robot.yml \
#       -f deploy/multi-host/robot.secure.yml up -d
#
# Copy the secrets folder to the compute host (or make per-host folders from one CA);
# keep ca.key on neither.  SECRETS picks the folder (default deploy/secure/secrets).

x-secure: &secure
  SENSORIMOTOR_BUS_CONNECT: '["tls/router:7447"]'

services:
  router:
    command: ["python", "-m", "services.router.main", "--listen", "tls/0.0.0.0:7447",
              "--zenoh-config", "/run/secrets/router.json5"]
    secrets: [ca.pem, router.pem, router.key, router.json5, users.txt,
              observer.pem, observer.key, observer.json5]
    healthcheck:
      test: ["CMD", "env", "SENSORIMOTOR_BUS_CONNECT=[\"tls/localhost:7447\"]",
             "ZENOH_CONFIG=/run/secrets/observer.json5",
             "python", "-m", "sensorimotor.transport.health", "router"]
  sim:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/sim.json5}
    secrets: [ca.pem, sim.pem, sim.key, sim.json5]
  camera:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/camera.json5}
    secrets: [ca.pem, camera.pem, camera.key, camera.json5]
  force:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/force.json5}
    secrets: [ca.pem, force.pem, force.key, force.json5]
  ultrasound:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/ultrasound.json5}
    secrets: [ca.pem, ultrasound.pem, ultrasound.key, ultrasound.json5]

secrets:
  ca.pem: {file: "${SECRETS:-../secure/secrets}/ca.pem"}
  users.txt: {file: "${SECRETS:-../secure/secrets}/users.txt"}
  router.json5: {file: "${SECRETS:-../secure/secrets}/docker/router.json5"}
  router.pem: {file: "${SECRETS:-../secure/secrets}/router.pem"}
  router.key: {file: "${SECRETS:-../secure/secrets}/router.key"}
  sim.json5: {file: "${SECRETS:-../secure/secrets}/docker/sim.json5"}
  sim.pem: {file: "${SECRETS:-../secure/secrets}/sim.pem"}
  sim.key: {file: "${SECRETS:-../secure/secrets}/sim.key"}
  camera.json5: {file: "${SECRETS:-../secure/secrets}/docker/camera.json5"}
  camera.pem: {file: "${SECRETS:-../secure/secrets}/camera.pem"}
  camera.key: {file: "${SECRETS:-../secure/secrets}/camera.key"}
  force.json5: {file: "${SECRETS:-../secure/secrets}/docker/force.json5"}
  force.pem: {file: "${SECRETS:-../secure/secrets}/force.pem"}
  force.key: {file: "${SECRETS:-../secure/secrets}/force.key"}
  ultrasound.json5: {file: "${SECRETS:-../secure/secrets}/docker/ultrasound.json5"}
  ultrasound.pem: {file: "${SECRETS:-../secure/secrets}/ultrasound.pem"}
  ultrasound.key: {file: "${SECRETS:-../secure/secrets}/ultrasound.key"}
  observer.json5: {file: "${SECRETS:-../secure/secrets}/docker/observer.json5"}
  observer.pem: {file: "${SECRETS:-../secure/secrets}/observer.pem"}
  observer.key: {file: "${SECRETS:-../secure/secrets}/observer.key"}

# The secure profile: TLS with client certificates, a password per identity, and the
# router's access control (only the controller may put robot/command, a sensor only its
# own features, only the operator may ask the */control queryables; reads are open).
#
#   deploy/secure/make-secrets.sh                          # once: CA, certificates, passwords
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
#   sensorimotor status --router tls/localhost:7447 \
#       --zenoh-config deploy/secure/secrets/operator.json5
#
# (Debian's docker-compose 1.29: the same with `docker-compose`.)  Each container gets its
# own identity's files as Docker secrets under /run/secrets; SECRETS picks the folder
# (default deploy/secure/secrets).  Add `--profile ultrasound`, `alt`, `record` or `viz`
# as without it.

x-secure: &secure
  SENSORIMOTOR_BUS_CONNECT: '["tls/router:7447"]'

services:
  router:
    command: ["python", "-m", "services.router.main", "--listen", "tls/0.0.0.0:7447",
              "--zenoh-config", "/run/secrets/router.json5"]
    secrets: [ca.pem, router.pem, router.key, router.json5, users.txt,
              observer.pem, observer.key, observer.json5]
    healthcheck:
      # (as the observer: a client with the router's file would apply its ACL to itself)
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
  tracker:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/tracker.json5}
    secrets: [ca.pem, tracker.pem, tracker.key, tracker.json5]
  estimator:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/estimator.json5}
    secrets: [ca.pem, estimator.pem, estimator.key, estimator.json5]
  controller:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/controller.json5}
    secrets: [ca.pem, controller.pem, controller.key, controller.json5]
  recorder:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/recorder.json5}
    secrets: [ca.pem, recorder.pem, recorder.key, recorder.json5]
  viz:
    environment: {<<: *secure, ZENOH_CONFIG: /run/secrets/viz.json5}
    secrets: [ca.pem, viz.pem, viz.key, viz.json5]

secrets:
  ca.pem: {file: "${SECRETS:-./deploy/secure/secrets}/ca.pem"}
  users.txt: {file: "${SECRETS:-./deploy/secure/secrets}/users.txt"}
  router.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/router.json5"}
  router.pem: {file: "${SECRETS:-./deploy/secure/secrets}/router.pem"}
  router.key: {file: "${SECRETS:-./deploy/secure/secrets}/router.key"}
  sim.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/sim.json5"}
  sim.pem: {file: "${SECRETS:-./deploy/secure/secrets}/sim.pem"}
  sim.key: {file: "${SECRETS:-./deploy/secure/secrets}/sim.key"}
  camera.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/camera.json5"}
  camera.pem: {file: "${SECRETS:-./deploy/secure/secrets}/camera.pem"}
  camera.key: {file: "${SECRETS:-./deploy/secure/secrets}/camera.key"}
  force.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/force.json5"}
  force.pem: {file: "${SECRETS:-./deploy/secure/secrets}/force.pem"}
  force.key: {file: "${SECRETS:-./deploy/secure/secrets}/force.key"}
  ultrasound.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/ultrasound.json5"}
  ultrasound.pem: {file: "${SECRETS:-./deploy/secure/secrets}/ultrasound.pem"}
  ultrasound.key: {file: "${SECRETS:-./deploy/secure/secrets}/ultrasound.key"}
  tracker.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/tracker.json5"}
  tracker.pem: {file: "${SECRETS:-./deploy/secure/secrets}/tracker.pem"}
  tracker.key: {file: "${SECRETS:-./deploy/secure/secrets}/tracker.key"}
  estimator.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/estimator.json5"}
  estimator.pem: {file: "${SECRETS:-./deploy/secure/secrets}/estimator.pem"}
  estimator.key: {file: "${SECRETS:-./deploy/secure/secrets}/estimator.key"}
  controller.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/controller.json5"}
  controller.pem: {file: "${SECRETS:-./deploy/secure/secrets}/controller.pem"}
  controller.key: {file: "${SECRETS:-./deploy/secure/secrets}/controller.key"}
  recorder.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/recorder.json5"}
  recorder.pem: {file: "${SECRETS:-./deploy/secure/secrets}/recorder.pem"}
  recorder.key: {file: "${SECRETS:-./deploy/secure/secrets}/recorder.key"}
  viz.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/viz.json5"}
  viz.pem: {file: "${SECRETS:-./deploy/secure/secrets}/viz.pem"}
  viz.key: {file: "${SECRETS:-./deploy/secure/secrets}/viz.key"}
  observer.json5: {file: "${SECRETS:-./deploy/secure/secrets}/docker/observer.json5"}
  observer.pem: {file: "${SECRETS:-./deploy/secure/secrets}/observer.pem"}
  observer.key: {file: "${SECRETS:-./deploy/secure/secrets}/observer.key"}

# sensorimotor: the whole stack, one container per service, over one Zenoh router.
#
#   docker compose up                      # the beam scene
#   SCENE=ultrasound docker compose --profile ultrasound up
#   sensorimotor swap camera tracker       # swap (it adopts the tracker, then stops one, starts the other)
#   docker compose --profile record up     # and record the run (./recordings/*.mcap)
#   docker compose --profile viz up        # and the live view: Foxglove on ws://localhost:8765
#
# It reads SCENE (beam), METHOD (kalman), MODE (realtime), ROBOT (robot), ROUTER_PORT
# (7447), SENSORIMOTOR_IMAGE and BASE_IMAGE from the environment or an .env file; every
# SENSORIMOTOR_* setting (docs/operations.md) can be added under `environment`.
#
# No registry here?  deploy/offline-images.sh builds the base image and the wheelhouse
# from Debian's packages and PyPI first (then BASE_IMAGE=sensorimotor-base:bookworm).
# Works with Compose v2 (`docker compose`) and Debian's docker-compose 1.29.
# The official Zenoh router instead of the Python one:
#   COMPOSE_FILE=docker-compose.yml:deploy/zenohd.yml docker compose up

x-service: &service
  image: ${SENSORIMOTOR_IMAGE:-sensorimotor:latest}
  restart: unless-stopped
  init: true
  environment: &environment
    SENSORIMOTOR_BUS_CONNECT: '["tcp/router:7447"]'
    SENSORIMOTOR_BUS_ROBOT: ${ROBOT:-robot}
    SENSORIMOTOR_BUS_CONNECT_TIMEOUT: "60"
    SENSORIMOTOR_SCENE: ${SCENE:-beam}
    MUJOCO_GL: egl
  # Started with the router, not after its health: each service dials it until
  # SENSORIMOTOR_BUS_CONNECT_TIMEOUT, and the stack was healthy in 8 s instead of 18
  # (a health check runs 5 s after its container starts: waiting for the router's, then
  # the services' own, took two).  The same for the camera and the controller below.
  depends_on:
    router:
      condition: service_started
  networks: [bus]

x-health: &health
  interval: 5s
  timeout: 8s
  retries: 6
  start_period: 20s

services:
  router:
    image: ${SENSORIMOTOR_IMAGE:-sensorimotor:latest}
    restart: unless-stopped
    init: true
    command: ["python", "-m", "services.router.main", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      SENSORIMOTOR_BUS_ROBOT: ${ROBOT:-robot}
    ports:
      # host tools (queries, targets) reach the stack here; loopback only
      - "127.0.0.1:${ROUTER_PORT:-7447}:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "env", "SENSORIMOTOR_BUS_CONNECT=[\"tcp/127.0.0.1:7447\"]",
             "python", "-m", "sensorimotor.transport.health", "router"]
    networks: [bus]

  sim:
    <<: *service
    # The one image every service runs (`docker compose up --build` builds it here).
    build:
      context: .
      dockerfile: deploy/Dockerfile
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    command: ["python", "-m", "services.sim.main", "--mode", "${MODE:-realtime}"]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "sim"]

  camera:
    <<: *service
    command: ["python", "-m", "services.camera.main"]
    depends_on:
      sim:
        condition: service_started
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "camera"]

  force:
    <<: *service
    command: ["python", "-m", "services.force.main", "--scene", "ultrasound"]
    # The force/torque sensor exists in the ultrasound scene only.
    profiles: [ultrasound]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "force"]

  ultrasound:
    <<: *service
    command: ["python", "-m", "services.ultrasound.main", "--scene", "ultrasound"]
    profiles: [ultrasound]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "ultrasound"]

  tracker:
    <<: *service
    command: ["python", "-m", "services.tracker.main"]
    # Ready to swap in for the camera: same features, another pipeline.
    profiles: [alt]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "tracker"]

  recorder:
    <<: *service
    # Every key of the robot to MCAP, in $RECORD_DIR (./recordings) on the host:
    #   docker compose --profile record up      (sensorimotor recorder stop|start|split)
    command: ["python", "-m", "services.recorder.main", "--folder", "/recordings",
              "--max-seconds", "${RECORD_ROTATE:-0}"]
    profiles: [record]
    volumes:
      - ${RECORD_DIR:-./recordings}:/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "recorder"]

  viz:
    <<: *service
    # The live view for the Foxglove app: ws://localhost:8765 (loopback only)
    command: ["python", "-m", "services.viz.main", "--host", "0.0.0.0", "--port", "8765"]
    profiles: [viz]
    ports:
      - "127.0.0.1:${VIZ_PORT:-8765}:8765"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "viz"]

  estimator:
    <<: *service
    # It adopts only the scene's own sensor services (the beam's camera; the ultrasound's
    # camera, force and ultrasound): a stranger with a token and features is ignored, and
    # the tracker joins by `sensorimotor swap camera tracker` (or `sensorimotor adopt`)
    command: ["python", "-m", "services.estimator.main",
              "--method", "${METHOD:-kalman}", "--snapshot", "/data/estimator.msgpack"]
    volumes:
      - estimator-data:/data
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "estimator"]

  controller:
    <<: *service
    # its targets survive a restart (the default target otherwise)
    command: ["python", "-m", "services.controller.main", "--state-file",
              "/data/controller.state"]
    volumes:
      - controller-data:/data
    depends_on:
      estimator:
        condition: service_started
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "controller"]

volumes:
  estimator-data:
  controller-data:

networks:
  bus:

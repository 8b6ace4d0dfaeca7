# The robot host: its own router, the simulated robot and its sensors.
#
#   docker compose -f deploy/multi-host/robot.yml up -d
#
# Its router listens for the compute host's router on ROUTER_BIND:ROUTER_PORT (default
# 127.0.0.1:7447: set ROUTER_BIND to an address the compute host can reach).

x-service: &service
  image: ${SENSORIMOTOR_IMAGE:-sensorimotor:latest}
  restart: unless-stopped
  init: true
  environment:
    SENSORIMOTOR_BUS_CONNECT: '["tcp/router:7447"]'
    SENSORIMOTOR_BUS_ROBOT: ${ROBOT:-robot}
    SENSORIMOTOR_BUS_CONNECT_TIMEOUT: "60"
    SENSORIMOTOR_SCENE: ${SCENE:-beam}
    MUJOCO_GL: egl
  depends_on:
    router:
      condition: service_started  # (it dials the router until connected: ../../docker-compose.yml)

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
      - "${ROUTER_BIND:-127.0.0.1}:${ROUTER_PORT:-7447}:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "env", "SENSORIMOTOR_BUS_CONNECT=[\"tcp/127.0.0.1:7447\"]",
             "python", "-m", "sensorimotor.transport.health", "router"]

  sim:
    <<: *service
    command: ["python", "-m", "services.sim.main", "--mode", "${MODE:-realtime}"]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "sim"]

  camera:
    <<: *service
    command: ["python", "-m", "services.camera.main"]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "camera"]

  force:
    <<: *service
    command: ["python", "-m", "services.force.main", "--scene", "ultrasound"]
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

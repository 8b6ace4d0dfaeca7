# The compute host: its own router, linked to the robot host's, the estimator and the
# controller.
#
#   ROBOT_ROUTER=tcp/robot-host.example:7447 docker compose -f deploy/multi-host/compute.yml up -d
#
# Only the two routers talk across hosts (router to router); each host's services reach
# their own router.  Host tools use this router at 127.0.0.1:${ROUTER_PORT:-7448}.

x-service: &service
  image: ${SENSORIMOTOR_IMAGE:-sensorimotor:latest}
  restart: unless-stopped
  init: true
  environment:
    SENSORIMOTOR_BUS_CONNECT: '["tcp/router:7447"]'
    SENSORIMOTOR_BUS_ROBOT: ${ROBOT:-robot}
    SENSORIMOTOR_BUS_CONNECT_TIMEOUT: "60"
    SENSORIMOTOR_SCENE: ${SCENE:-beam}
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
    command: ["python", "-m", "services.router.main", "--listen", "tcp/0.0.0.0:7447",
              "--connect", "${ROBOT_ROUTER:?set ROBOT_ROUTER=tcp/<robot host>:<port>}"]
    environment:
      SENSORIMOTOR_BUS_ROBOT: ${ROBOT:-robot}
    # For a robot host on this machine (the one-machine test): its published port.
    extra_hosts:
      - "robot-host:host-gateway"
    ports:
      - "127.0.0.1:${ROUTER_PORT:-7448}:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "env", "SENSORIMOTOR_BUS_CONNECT=[\"tcp/127.0.0.1:7447\"]",
             "python", "-m", "sensorimotor.transport.health", "router"]

  estimator:
    <<: *service
    command: ["python", "-m", "services.estimator.main",
              "--method", "${METHOD:-kalman}", "--snapshot", "/data/estimator.msgpack"]
    volumes:
      - estimator-data:/data
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "estimator"]

  controller:
    <<: *service
    command: ["python", "-m", "services.controller.main", "--state-file",
              "/data/controller.state"]
    volumes:
      - controller-data:/data
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "sensorimotor.transport.health", "controller"]

volumes:
  estimator-data:
  controller-data:

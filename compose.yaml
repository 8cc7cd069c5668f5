# STEMbot on Docker Compose (docs/deployment.md says it all; `make images` builds the images).
#
#   docker compose --profile sim up                 # everything on one host, simulated robot + mission
#   docker compose --profile perception up          # GPU/perception host: router, slam, segmenter, mapper, planner
#   ZENOH_ROUTER=tcp/gpu-host:7447 docker compose --profile robot up bridge   # robot host: the bridge only
#   docker compose -f compose.yaml -f compose.gpu.yaml --profile perception up   # slam + segmenter on the GPU
#
# Two networks, as on a rig: `robot` (the bridge / simulated robot) and `perception` (slam,
# segmenter, mapper, planner). Only the router sits on both, so every message between the two
# sides goes through it and its access control (deploy/zenoh/router.json5): only the planner may
# put cmd/action, the operator goals and cmd/estop, the bridge cmd/status (default deny).
# Every service authenticates as its own Zenoh user with a password from deploy/zenoh/secrets/
# (`make credentials` writes them).
#
# Variables (all optional): STEMBOT_VARIANT (cpu), BASE_IMAGE (stembot-base:bookworm),
# SEGMENTER_IMAGE (another segmenter image that keeps the semantics/labels contract),
# ZENOH_ROUTER (tcp/router:7447), ROUTER_PORT (7447, published for laptops), ROUTER_BIND (the host
# address it is published on, 0.0.0.0), ZENOH_SECRETS
# (./deploy/zenoh/secrets), STEMBOT_ROBOT, STEMBOT_LOG, NANO_DEVICE (/dev/ttyUSB0),
# SIM_PLANT / SIM_SEED / SIM_CLIMB (the sim profile's mission).
name: stembot

x-bus: &bus
  ZENOH_CONNECT: ${ZENOH_ROUTER:-tcp/router:7447}
  ZENOH_MULTICAST: "false"
  ZENOH_PASSWORD_FILE: /run/secrets/zenoh
  STEMBOT_ROBOT: ${STEMBOT_ROBOT:-stembot}
  STEMBOT_LOG: ${STEMBOT_LOG:-INFO}

x-service: &service
  restart: unless-stopped
  init: true
  stop_grace_period: 10s
  # the entrypoint drops root for the `stembot` user; nothing may gain privileges after that
  security_opt: ["no-new-privileges:true"]
  volumes:
    - mission:/run/stembot/mission:ro
  depends_on:
    mission-setup:
      condition: service_completed_successfully
      required: false

x-perception: &perception
  <<: *service
  profiles: [perception, sim]
  networks: [perception]

x-build: &build
  context: .
  args:
    BASE_IMAGE: stembot-runtime:${STEMBOT_VARIANT:-cpu}

services:
  # -- images only: the shared runtime every service image starts from -------------------------
  runtime:
    profiles: [build]
    image: stembot-runtime:${STEMBOT_VARIANT:-cpu}
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile.runtime
      args:
        BASE_IMAGE: ${BASE_IMAGE:-stembot-base:bookworm}
        VARIANT: ${STEMBOT_VARIANT:-cpu}

  # -- the router: on both networks, published for laptops --------------------------------------
  router:
    image: stembot-router:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/router.Dockerfile
    restart: unless-stopped
    init: true
    security_opt: ["no-new-privileges:true"]
    ports:
      # ROUTER_BIND: the host address laptops and a remote robot host reach the router on
      # (127.0.0.1: this host only)
      - "${ROUTER_BIND:-0.0.0.0}:${ROUTER_PORT:-7447}:7447"
    networks: [robot, perception]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/stembot/zenoh/router.json5:ro
    secrets:
      - source: credentials
        target: /run/secrets/credentials.txt
    environment:
      STEMBOT_LOG: ${STEMBOT_LOG:-INFO}
      # the entrypoint copies the dictionary where router.json5 names it, for the unprivileged user
      STEMBOT_PRIVATE_FILES: /run/secrets/credentials.txt:/opt/stembot/deploy/zenoh/secrets/credentials.txt
    healthcheck:
      test: ["CMD", "stembot-healthcheck", "--tcp", "7447"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  # -- robot host ---------------------------------------------------------------------------------
  bridge:
    <<: *service
    profiles: [robot]
    image: stembot-bridge:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/bridge.Dockerfile
    networks: [robot]
    volumes: []
    depends_on: []
    devices:
      # the Nano's USB serial adapter, seen as /dev/ttyUSB0 inside (serial.port's default)
      - ${NANO_DEVICE:-/dev/ttyUSB0}:/dev/ttyUSB0
    # the D405 on USB: librealsense opens /dev/bus/usb directly; the rule lets a replugged
    # camera (new device node, USB major 189) in without restarting the container
    device_cgroup_rules:
      - "c 189:* rmw"
    environment:
      <<: *bus
      ZENOH_USER: bridge
    secrets:
      - source: bridge_password
        target: zenoh
    healthcheck: &health
      test: ["CMD", "stembot-healthcheck", "bridge"]
      interval: 15s
      timeout: 12s
      retries: 3
      start_period: 60s

  # the bridge hosting the simulated plant, robot and emulated Nano (sim profile)
  sim:
    <<: *service
    profiles: [sim]
    image: stembot-bridge:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/bridge.Dockerfile
    networks: [robot]
    environment:
      <<: *bus
      ZENOH_USER: bridge
      # a peer that also connects to its own loopback: a probe started there with `docker exec`
      # (deploy/ci/robot_probe.py) reads robot/state straight from the bridge, even while the
      # robot network is cut (the CI stage's fault checks); without a probe it just retries
      # (SIM_ZENOH_MODE=client: the rig's bridge mode, which the CI's third run cuts too)
      ZENOH_MODE: ${SIM_ZENOH_MODE:-peer}
      ZENOH_CONNECT: ${ZENOH_ROUTER:-tcp/router:7447},tcp/127.0.0.1:7448
      STEMBOT_BRIDGE_MODE: sim
      STEMBOT_BRIDGE_CAMERA__SOURCE: sim
      STEMBOT_BRIDGE_SIM__PLANT: ${SIM_PLANT:-dracaena}
    secrets:
      - source: bridge_password
        target: zenoh
    healthcheck: *health

  # -- perception host ----------------------------------------------------------------------------
  slam:
    <<: *perception
    image: stembot-slam:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/slam.Dockerfile
    volumes:
      - mission:/run/stembot/mission:ro
      - slam-state:/var/lib/stembot     # the resume file: a restarted SLAM continues from its last pose
    environment:
      <<: *bus
      ZENOH_USER: slam
      # resume after a crash or restart (on by default; `docker compose down -v` starts afresh)
      STEMBOT_SLAM_RESUME_FILE: /var/lib/stembot/slam-resume.json
    secrets:
      - source: slam_password
        target: zenoh
    healthcheck:
      <<: *health
      test: ["CMD", "stembot-healthcheck", "slam"]
      start_period: 120s

  segmenter:
    <<: *perception
    # any image that keeps the contract (camera/rgbd in, semantics/labels out, liveliness token
    # alive/segmenter) drops in: SEGMENTER_IMAGE=lab/segformer:1 docker compose ... up --no-build
    image: ${SEGMENTER_IMAGE:-stembot-segmenter:cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/segmenter.Dockerfile
    environment:
      <<: *bus
      ZENOH_USER: segmenter
    secrets:
      - source: segmenter_password
        target: zenoh
    healthcheck:
      <<: *health
      test: ["CMD-SHELL", "${SEGMENTER_HEALTHCHECK:-stembot-healthcheck segmenter}"]
      start_period: 120s

  mapper:
    <<: *perception
    image: stembot-mapper:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/mapper.Dockerfile
    volumes:
      - mission:/run/stembot/mission:ro
      - mapper-state:/var/lib/stembot   # the resume map: a restarted mapper keeps what it had mapped
    environment:
      <<: *bus
      ZENOH_USER: mapper
      # resume after a crash or restart (on by default; `docker compose down -v` starts afresh)
      STEMBOT_MAPPER_RESUME_FILE: /var/lib/stembot/mapper-map.bin
    secrets:
      - source: mapper_password
        target: zenoh
    healthcheck:
      <<: *health
      test: ["CMD", "stembot-healthcheck", "mapper"]
      start_period: 120s

  planner:
    <<: *perception
    image: stembot-planner:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/planner.Dockerfile
    volumes:
      - mission:/run/stembot/mission:ro
      - planner-state:/var/lib/stembot  # the resume file: a restarted planner keeps its goal
    environment:
      <<: *bus
      ZENOH_USER: planner
      # resume after a crash or restart (on by default; `docker compose down -v` starts afresh)
      STEMBOT_PLANNER_RESUME_FILE: /var/lib/stembot/planner-goal.bin
    secrets:
      - source: planner_password
        target: zenoh
    healthcheck:
      <<: *health
      test: ["CMD", "stembot-healthcheck", "planner"]
      start_period: 120s

  # the pest detector (camera/rgbd + slam/pose in, semantics/detections + semantics/pests out;
  # docs/detector.md): on the perception host for inspections, its own profile so that a point-goal
  # stack (`--profile perception`, `--profile sim`) runs as before:
  #   docker compose --profile perception --profile inspect up
  # It runs from the shared runtime image, which holds every service's code. Its Zenoh user
  # `detector` has its password (deploy/zenoh/secrets/detector.password, make-credentials.sh) and
  # the router's ACL rules for its keys (deploy/zenoh/router.json5, from common/access.py).
  detector:
    <<: *perception
    profiles: [inspect]
    image: stembot-runtime:${STEMBOT_VARIANT:-cpu}
    command: ["python", "-m", "services.semantics.detector"]
    environment:
      <<: *bus
      ZENOH_USER: detector
      STEMBOT_SERVICE: detector
    secrets:
      - source: detector_password
        target: zenoh
    healthcheck:
      <<: *health
      test: ["CMD", "stembot-healthcheck", "detector"]
      start_period: 120s

  # -- the sim profile's mission ------------------------------------------------------------------
  # one-shot: writes the services' settings of the mission (start pose, plant, planner steps)
  mission-setup:
    profiles: [sim]
    image: stembot-mission:${STEMBOT_VARIANT:-cpu}
    build:
      <<: *build
      dockerfile: deploy/docker/mission.Dockerfile
    network_mode: none
    restart: "no"
    volumes:
      - mission:/run/stembot/mission
    command: ["stembot", "demo", "--write-env", "/run/stembot/mission/mission.env",
              "--plant", "${SIM_PLANT:-dracaena}", "--seed", "${SIM_SEED:-0}", "--climb", "${SIM_CLIMB:-0.15}"]

  # the supervisor, like an operator's laptop (user operator: it sends goals): waits for the
  # stack, sends the goal, writes the report to ./out/compose-demo and exits 0 when it is reached
  mission:
    profiles: [sim]
    image: stembot-mission:${STEMBOT_VARIANT:-cpu}
    networks: [perception]
    restart: "no"
    depends_on:
      mission-setup:
        condition: service_completed_successfully
    volumes:
      - ./out/compose-demo:/out
    environment:
      <<: *bus
      ZENOH_USER: operator
      STEMBOT_STATE_DIRS: /out
    secrets:
      - source: operator_password
        target: zenoh
    command: ["stembot", "demo", "--attach", "-e", "${ZENOH_ROUTER:-tcp/router:7447}", "--out", "/out",
              "--plant", "${SIM_PLANT:-dracaena}", "--seed", "${SIM_SEED:-0}", "--climb", "${SIM_CLIMB:-0.15}",
              "--timeout", "${SIM_TIMEOUT:-480}"]

networks:
  robot: {}
  perception: {}

volumes:
  mission: {}
  slam-state: {}
  mapper-state: {}
  planner-state: {}

secrets:
  credentials:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/credentials.txt
  bridge_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/bridge.password
  slam_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/slam.password
  segmenter_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/segmenter.password
  mapper_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/mapper.password
  planner_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/planner.password
  operator_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/operator.password
  detector_password:
    file: ${ZENOH_SECRETS:-./deploy/zenoh/secrets}/detector.password

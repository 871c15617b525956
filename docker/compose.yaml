# Kestrel with Docker Compose: the simulated vehicle, the agent flying it, TensorBoard.
#
#   docker compose -f docker/compose.yaml up --build          # bridge + agent + tensorboard
#   docker compose -f docker/compose.yaml --profile px4 up px4 agent-px4   # PX4 SITL instead
#
# NOT run here (no Docker engine where this was written). What was checked, by
# tests/e2e/test_docker_files.py: every command below parses with the kestrel CLI, and the bridge
# and agent commands (ports and durations aside) fly end to end without Docker; the agent-px4
# command was run against Kestrel's bridge standing in for PX4 SITL (sending to the agent's
# 14540 as PX4 does). The PX4 image itself, its arguments and host networking are unverified.
#
# Results (endurance.csv, summary.json, endurance.png, ...) land in the `runs` volume, which
# TensorBoard reads (training runs written there show up too).

name: kestrel

x-kestrel: &kestrel
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: kestrel:latest
  volumes:
    - runs:/opt/kestrel/runs

services:
  # The simulated PX4 vehicle in real time, on PX4 SITL's port numbers: the agent's link is
  # latched as the partner of 14540; 14550 is published for a ground station on the host that
  # sends first (MAVProxy --master=udpout:127.0.0.1:14550, or a QGC UDP link to that address).
  bridge:
    <<: *kestrel
    command: ["kestrel", "bridge", "--world", "simple", "--clock", "realtime",
              "--mavlink", "udpin:0.0.0.0:14540", "--mavlink", "udpin:0.0.0.0:14550"]
    ports:
      - "14550:14550/udp"

  # The agent: an endurance run of the reactive policy through the real link, in real time.
  # (`kestrel fly` needs a lockstep bridge; `kestrel endurance` flies a real-time one.)
  agent:
    <<: *kestrel
    depends_on:
      - bridge
    command: ["kestrel", "endurance", "--connect", "udpout:bridge:14540", "--policy", "reactive",
              "--minutes", "30", "--out", "runs/endurance-compose", "--quiet"]

  tensorboard:
    <<: *kestrel
    command: ["tensorboard", "--logdir", "/opt/kestrel/runs", "--host", "0.0.0.0",
              "--port", "6006"]
    ports:
      - "6006:6006"

  # --profile px4: PX4 SITL (Gazebo, headless) instead of the bridge. Image
  # jonasvautherin/px4-gazebo-headless (unverified here; pin a tag you have tested). Its
  # arguments are the addresses it sends MAVLink to (QGC, then the offboard API on 14540);
  # with host networking both are this host. Linux only (network_mode: host).
  px4:
    profiles: ["px4"]
    image: jonasvautherin/px4-gazebo-headless:latest
    network_mode: host
    command: ["127.0.0.1", "127.0.0.1"]

  # PX4 cannot be reset by the agent (it refuses Kestrel's sim reset, so the env flies no
  # episodes on it) and sends no camera frames: the agent records the link and its own
  # process for 30 minutes, flying nothing (--monitor-only).
  agent-px4:
    <<: *kestrel
    profiles: ["px4"]
    network_mode: host
    depends_on:
      - px4
    command: ["kestrel", "endurance", "--connect", "udpin:0.0.0.0:14540", "--monitor-only",
              "--minutes", "30", "--out", "runs/endurance-px4", "--quiet"]

volumes:
  runs:

# A swarm on one Docker host: the simulator node in real time, a policy server with the
# bundled Navigation model, one runtime per robot. Every process is a Zenoh peer; they meet
# at the policy server's endpoint and then connect to each other directly (gossip).
#   docker compose -f docker/compose.yaml up --build
# With a Zenoh router in the middle instead:
#   docker compose -f docker/compose.yaml -f docker/compose.router.yaml up --build
# More robots: raise --agents on sim-node and add a runtime-N service (each robot has its
# own id), see docs/docker.md.

x-hcswarm: &hcswarm
  image: hcswarm:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  # The image's tini forwards signals; `docker compose stop` sends SIGTERM, and every
  # hcswarm process stops its robots' wheels before it exits.
  stop_signal: SIGTERM
  stop_grace_period: 5s
  environment:
    RUST_LOG: info

x-runtime: &runtime
  <<: *hcswarm
  depends_on: [policy-server]

services:
  policy-server:
    <<: *hcswarm
    command:
      - policy-server
      - --swarm=lab
      - --bundle=/opt/hcswarm/models/mappo-navigation-3/3
      - --repository=/var/lib/hcswarm/repository
      - --admin=0.0.0.0:8686
      - --listen=tcp/0.0.0.0:7447
    environment:
      RUST_LOG: info
      HCSWARM_TOKEN: ${HCSWARM_TOKEN:?set HCSWARM_TOKEN to the admin API's bearer token}
    ports:
      - "127.0.0.1:8686:8686"
    volumes:
      - repository:/var/lib/hcswarm/repository

  sim-node:
    <<: *hcswarm
    depends_on: [policy-server]
    command:
      - sim-node
      - --swarm=lab
      - --task=navigation
      - --agents=3
      - --real-time
      - --episodes=0
      - --ready-timeout-s=120
      - --listen=tcp/0.0.0.0:0
      - --connect=tcp/policy-server:7447

  runtime-0:
    <<: *runtime
    command: [runtime, --swarm=lab, --robot=robot-0, --task=navigation, --agents=3, --listen=tcp/0.0.0.0:0, --connect=tcp/policy-server:7447]
  runtime-1:
    <<: *runtime
    command: [runtime, --swarm=lab, --robot=robot-1, --task=navigation, --agents=3, --listen=tcp/0.0.0.0:0, --connect=tcp/policy-server:7447]
  runtime-2:
    <<: *runtime
    command: [runtime, --swarm=lab, --robot=robot-2, --task=navigation, --agents=3, --listen=tcp/0.0.0.0:0, --connect=tcp/policy-server:7447]

volumes:
  repository:

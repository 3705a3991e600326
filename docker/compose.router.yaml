# Overlay: a Zenoh router in the middle; every hcswarm process connects to it.
#   docker compose -f docker/compose.yaml -f docker/compose.router.yaml up --build

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  policy-server:
    depends_on: [router]
    command:
      - policy-server
      - --swarm=lab
      - --bundle=/opt/hcswarm/models/mappo-navigation-3/3
      - --repository=/var/lib/hcswarm/repository
      - --admin=0.0.0.0:8686
      - --listen=tcp/0.0.0.0:7448
      - --connect=tcp/router:7447

  sim-node:
    depends_on: [router, policy-server]
    command:
      - sim-node
      - --swarm=lab
      - --task=navigation
      - --agents=3
      - --real-time
      - --episodes=0
      - --ready-timeout-s=120
      - --connect=tcp/router:7447

  runtime-0:
    depends_on: [router, policy-server]
    command: [runtime, --swarm=lab, --robot=robot-0, --task=navigation, --agents=3, --connect=tcp/router:7447]
  runtime-1:
    depends_on: [router, policy-server]
    command: [runtime, --swarm=lab, --robot=robot-1, --task=navigation, --agents=3, --connect=tcp/router:7447]
  runtime-2:
    depends_on: [router, policy-server]
    command: [runtime, --swarm=lab, --robot=robot-2, --task=navigation, --agents=3, --connect=tcp/router:7447]

# Overlay: a locked-down Zenoh router in the middle (mutual TLS, the swarm's ACL); every
# hcswarm process is a Zenoh client of it (a router relays between clients, not between
# peers), with its own certificate. First:
#   hcswarm zenoh-pki --out docker/pki --swarm lab --host router,localhost,127.0.0.1 --router-listen tls/0.0.0.0:7447
#   docker compose -f docker/compose.yaml -f docker/compose.router.yaml up --build
# The router is published on the host's loopback only; set HCSWARM_ROUTER_BIND=0.0.0.0 (or
# one interface's address) to let robots on other hosts in.

x-pki: &pki
  - ./pki:/etc/hcswarm/pki:ro

services:
  router:
    image: eclipse/zenoh:1.10.2
    # router.json5 is written by hcswarm zenoh-pki: TLS, the ACL inline, a 1 MiB message cap.
    command: ["-c", "/etc/zenoh/pki/router.json5"]
    volumes:
      - ./pki:/etc/zenoh/pki:ro
    ports:
      - "${HCSWARM_ROUTER_BIND:-127.0.0.1}:7447:7447"

  policy-server:
    depends_on: [router]
    volumes: *pki
    environment: &locked
      HCSWARM_ZENOH_TLS_DIR: /etc/hcswarm/pki
      HCSWARM_ZENOH_ACL: /etc/hcswarm/pki/acl.json5
      HCSWARM_ZENOH_IDENTITY: policy-server
    command:
      - policy-server
      - --swarm=lab
      - --bundle=/opt/hcswarm/models/mappo-navigation-3/3
      - --repository=/var/lib/hcswarm/repository
      - --admin=0.0.0.0:8686
      - --zenoh-mode=client
      - --connect=tls/router:7447

  sim-node:
    depends_on: [router, policy-server]
    volumes: *pki
    environment:
      <<: *locked
      HCSWARM_ZENOH_IDENTITY: sim-node
    command:
      - sim-node
      - --swarm=lab
      - --task=navigation
      - --agents=3
      - --real-time
      - --episodes=0
      - --ready-timeout-s=120
      - --zenoh-mode=client
      - --connect=tls/router:7447

  runtime-0:
    depends_on: [router, policy-server]
    volumes: *pki
    environment:
      <<: *locked
      HCSWARM_ZENOH_IDENTITY: robot-0
    command: [runtime, --swarm=lab, --robot=robot-0, --task=navigation, --agents=3, --zenoh-mode=client, --connect=tls/router:7447]
  runtime-1:
    depends_on: [router, policy-server]
    volumes: *pki
    environment:
      <<: *locked
      HCSWARM_ZENOH_IDENTITY: robot-1
    command: [runtime, --swarm=lab, --robot=robot-1, --task=navigation, --agents=3, --zenoh-mode=client, --connect=tls/router:7447]
  runtime-2:
    depends_on: [router, policy-server]
    volumes: *pki
    environment:
      <<: *locked
      HCSWARM_ZENOH_IDENTITY: robot-2
    command: [runtime, --swarm=lab, --robot=robot-2, --task=navigation, --agents=3, --zenoh-mode=client, --connect=tls/router:7447]

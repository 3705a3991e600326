# hcswarm's single binary in a slim image. Build from the repository root:
#   docker build -f docker/Dockerfile -t hcswarm .
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p hcswarm \
 && cp target/release/hcswarm /usr/local/bin/hcswarm

FROM debian:bookworm-slim
# tini as PID 1: it forwards SIGTERM and SIGINT to hcswarm (which stops the wheels before it
# exits) and reaps children; without an init, PID 1 ignores signals it has no handler for.
RUN apt-get update \
 && apt-get install -y --no-install-recommends tini \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --create-home --home-dir /var/lib/hcswarm hcswarm
COPY --from=build /usr/local/bin/hcswarm /usr/local/bin/hcswarm
COPY models /opt/hcswarm/models
USER hcswarm
WORKDIR /var/lib/hcswarm
ENTRYPOINT ["/usr/bin/tini", "--", "hcswarm"]
CMD ["--help"]

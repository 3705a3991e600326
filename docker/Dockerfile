# hcswarm's single binary in a slim image. Build from the repository root:
#   docker build -f docker/Dockerfile -t hcswarm .
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p hcswarm \
 && cp target/release/hcswarm /usr/local/bin/hcswarm

FROM debian:bookworm-slim
RUN useradd --system --create-home --home-dir /var/lib/hcswarm hcswarm
COPY --from=build /usr/local/bin/hcswarm /usr/local/bin/hcswarm
COPY models /opt/hcswarm/models
USER hcswarm
WORKDIR /var/lib/hcswarm
ENTRYPOINT ["hcswarm"]
CMD ["--help"]

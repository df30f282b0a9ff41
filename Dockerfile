# aorta-ssm: multi-stage build of the single binary; migrations and Swagger UI are embedded,
# so the runtime image needs no network and no files besides the binary.

FROM rust:1-bookworm AS build
WORKDIR /src
# Dependencies first, so editing the source does not rebuild them.
COPY Cargo.toml Cargo.lock ./
RUN mkdir -p src && echo 'fn main() {}' > src/main.rs && touch src/lib.rs \
    && cargo build --release --locked \
    && rm -rf src
COPY src ./src
COPY migrations ./migrations
COPY openapi ./openapi
# The dashboard's page and modules, embedded with include_str!.
COPY web ./web
# Touch so cargo sees the real sources as newer than the placeholder build.
RUN touch src/main.rs src/lib.rs && cargo build --release --locked \
    && cp target/release/aorta-ssm /aorta-ssm

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates tini \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/aorta-ssm --create-home aorta
COPY --from=build /aorta-ssm /usr/local/bin/aorta-ssm
USER aorta
WORKDIR /var/lib/aorta-ssm
# Inside a container the server must listen beyond loopback; publish the port to choose who
# reaches it. Bound beyond loopback, `serve` refuses to start until a key exists: make the first
# one on the data volume before starting the server (README, "Docker"):
#   docker run --rm -v aorta-data:/var/lib/aorta-ssm/data aorta-ssm \
#       keys create --tenant NAME --scopes read,write,admin
#   docker run -d -p 8080:8080 -v aorta-data:/var/lib/aorta-ssm/data aorta-ssm
# Untested here (no Docker engine on the development machines).
ENV AORTA_SSM_BIND=0.0.0.0:8080 \
    AORTA_SSM_DATA_DIR=/var/lib/aorta-ssm/data
VOLUME ["/var/lib/aorta-ssm/data"]
EXPOSE 8080
ENTRYPOINT ["/usr/bin/tini", "--", "/usr/local/bin/aorta-ssm"]
CMD ["serve"]

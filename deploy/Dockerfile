# The maxent image: one binary, every process of the cluster is a subcommand of it.
#
# On a machine with a registry (the ordinary path), from the repository root:
#   docker build -f deploy/Dockerfile -t maxent:latest .
# On a machine without one (no base image can be pulled), build the same runtime image from the
# host's own binary and libraries instead:
#   deploy/build-image.sh            # see that script
#
# Both images run `maxent` as a non-root user (uid 10001) with its data under /data.

# --- build ---------------------------------------------------------------------------------
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
# protoc comes from a crate; no system packages are needed.
RUN cargo build --release --locked -p maxent-cli \
    && cp target/release/maxent /maxent

# --- runtime -------------------------------------------------------------------------------
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --create-home maxent
COPY --from=build /maxent /usr/local/bin/maxent
USER maxent
WORKDIR /data
ENV RUST_LOG=info
ENTRYPOINT ["/usr/local/bin/maxent"]
CMD ["--help"]

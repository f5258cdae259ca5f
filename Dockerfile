# syntax=docker/dockerfile:1
# The fidvr image: coordinator and worker in one binary, with the shipped case files and
# configs. Multi-stage: the build stage has the Rust toolchain; the runtime is Debian slim with
# the binary, data/ and configs/, run as an unprivileged user.
#
#   docker build -t fidvr:0.1.0 .
#   docker run --rm fidvr:0.1.0 --help

FROM rust:1.88-bookworm AS build
WORKDIR /src
COPY . .
# The cache mounts keep the registry and build outputs between builds (BuildKit).
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target,id=fidvr-target \
    cargo build --release --locked -p cli && cp target/release/fidvr /usr/local/bin/fidvr && \
    strip /usr/local/bin/fidvr

FROM debian:bookworm-slim
RUN useradd --uid 10001 --user-group --no-create-home --shell /usr/sbin/nologin fidvr
COPY --from=build /usr/local/bin/fidvr /usr/local/bin/fidvr
COPY --from=build /src/data /opt/fidvr/data
COPY --from=build /src/configs /opt/fidvr/configs
# Case files named in a job (data/...) are read relative to the working directory.
WORKDIR /opt/fidvr
USER 10001:10001
EXPOSE 7070 9090
ENTRYPOINT ["/usr/local/bin/fidvr"]
CMD ["--help"]

# syntax=docker/dockerfile:1
# focusreg: build with the Rust toolchain, run on a slim Debian with only what serving needs.
#   docker build -f deploy/Dockerfile -t focusreg .        (from the repository root)

FROM rust:1.95-slim-bookworm AS builder
WORKDIR /src
# python3 + pip: scripts/setup.sh takes libonnxruntime.so out of the onnxruntime wheel.
# (Debian package versions are not pinned: bookworm's point releases replace them.)
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-pip ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY . .
# No PostgreSQL in the image: it is a separate service (compose, Kubernetes).
RUN FOCUSREG_SETUP_PG=0 ./scripts/setup.sh \
    && cargo build --release --locked \
    && mkdir -p /out/models \
    && if [ -d models ]; then cp -r models/. /out/models/; fi

FROM debian:bookworm-slim AS runtime
# curl: the health check.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --user-group --home-dir /var/lib/focusreg focusreg \
    && mkdir -p /var/lib/focusreg \
    && chown focusreg:focusreg /var/lib/focusreg
COPY --from=builder /src/.ort/lib/ /opt/focusreg/lib/
COPY --from=builder /out/models/ /opt/focusreg/models/
COPY --from=builder /src/target/release/focusreg /usr/local/bin/focusreg
ENV ORT_DYLIB_PATH=/opt/focusreg/lib/libonnxruntime.so \
    LD_LIBRARY_PATH=/opt/focusreg/lib \
    FOCUSREG_MODELS_DIR=/opt/focusreg/models \
    FOCUSREG_HTTP_ADDR=0.0.0.0:8080 \
    FOCUSREG_GRPC_ADDR=0.0.0.0:50051 \
    FOCUSREG_DATA_DIR=/var/lib/focusreg \
    FOCUSREG_LOG_JSON=true \
    RUST_LOG=info
USER 10001:10001
WORKDIR /var/lib/focusreg
VOLUME ["/var/lib/focusreg"]
EXPOSE 8080 50051
# Liveness: /healthz answers as soon as the process serves HTTP (readiness is /readyz).
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
    CMD ["curl", "-fsS", "http://127.0.0.1:8080/healthz"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/focusreg"]
CMD ["serve"]

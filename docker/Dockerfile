# aemc images: one multi-stage build, two slim non-root runtime targets.
#   docker build -f docker/Dockerfile --target server -t aemc-server .
#   docker build -f docker/Dockerfile --target plant  -t aemc-plant .
#   docker build -f docker/Dockerfile --target e2e    -t aemc-e2e .
#   docker build -f docker/Dockerfile --target etcd   -t aemc-etcd .
# The build stage uses the project's own scripts/setup (Debian packages + Paho MQTT C++ 1.2.0
# built from Debian's source package, verified by sha256), exactly as on a lab machine.

FROM debian:bookworm AS build
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY CMakeLists.txt CMakePresets.json ./
COPY cmake cmake
COPY scripts scripts
RUN AEMC_SETUP_PROFILE=build ./scripts/setup
COPY . .
RUN cmake --preset default -DBUILD_TESTING=OFF -DAEMC_BUILD_BENCH=OFF \
    && cmake --build --preset default --target aemc-server aemc-plant aemc-sim

FROM debian:bookworm-slim AS runtime
ENV DEBIAN_FRONTEND=noninteractive
# Shared libraries of the binaries: Paho C (Debian), OpenSSL, spdlog and fmt; libcurl for
# aemc-server's etcd client (its cluster mode); prometheus-cpp and civetweb for its /metrics
# (tests/docker/check_compose.py checks this list against the built binaries' NEEDED entries).
RUN apt-get update && apt-get install -y --no-install-recommends \
      libpaho-mqtt1.3 libssl3 libspdlog1.10 libfmt9 libcurl4 libprometheus-cpp-core1.0 \
      libcivetweb1 ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin aemc
COPY --from=build /src/build/bin/aemc-server /src/build/bin/aemc-plant /src/build/bin/aemc-sim \
     /usr/local/bin/
COPY config /etc/aemc
USER aemc

FROM runtime AS server
ENTRYPOINT ["aemc-server"]
CMD ["--config", "/etc/aemc/server.json"]

FROM runtime AS plant
ENTRYPOINT ["aemc-plant"]
CMD ["--config", "/etc/aemc/plant-cil.json", "--no-status"]

# The end-to-end checker: the same tests/e2e/e2e.py as the native CI run, pointed at the
# compose broker and services (--external) instead of starting its own processes.
FROM runtime AS e2e
USER root
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-paho-mqtt \
    && rm -rf /var/lib/apt/lists/*
COPY tests/e2e /opt/aemc/e2e
USER aemc
ENTRYPOINT ["/usr/bin/python3", "/opt/aemc/e2e/e2e.py"]

# etcd for the cluster profile of docker-compose.yml: Debian's etcd-server 3.4, one member
# (a deployment runs three: docs/deployment.md).
FROM debian:bookworm-slim AS etcd
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update && apt-get install -y --no-install-recommends etcd-server \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10002 --create-home --home-dir /var/lib/aemc-etcd \
         --shell /usr/sbin/nologin etcd-aemc
USER etcd-aemc
ENTRYPOINT ["etcd", "--data-dir", "/var/lib/aemc-etcd/data", \
            "--listen-client-urls", "http://0.0.0.0:2379", "--advertise-client-urls", "http://etcd:2379"]

# iob in a container, built from a clean checkout with the pinned versions (torch 2.13.0,
# MuJoCo 3.17.0, Meta-World 3.1.1 assets) by the same deploy/setup.sh and deploy/dist.sh as
# on a workstation. The image holds only the relocatable install of `make dist`.
#
# CPU (learner and actors):
#   docker build -f deploy/Dockerfile -t iob:cpu .
# CUDA learner (libtorch's CUDA backend; run with --gpus all):
#   docker build -f deploy/Dockerfile -t iob:cuda \
#     --build-arg DIST_FLAGS=--cuda --build-arg RUNTIME=nvidia/cuda:13.0.2-runtime-ubuntu24.04 .
#
#   docker run --rm iob:cpu env bench --task reach-v3 --steps 2000
#   docker run --rm -v "$PWD/runs:/runs" iob:cpu launch --config configs/quickstart.toml --out /runs/q
#
# Linted in CI by tests/deploy.rs with hadolint (deploy/requirements-test.txt).

ARG RUNTIME=debian:bookworm-slim

FROM rust:1.95-bookworm AS build
# libclang for bindgen (iceoryx2), python3-venv for deploy/setup.sh's venv. Debian's own
# packages are not pinned (DL3008): a stable point release replaces the exact versions;
# what the results depend on is pinned (Rust 1.95, deploy/requirements.txt, Cargo.lock).
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends clang libclang-dev python3-venv \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
ARG DIST_FLAGS=""
# setup.sh installs the pinned torch/mujoco/metaworld into /root/.cache/iob; dist.sh
# copies what the binaries link out of it into /dist.
RUN bash deploy/setup.sh \
    && cargo build --release --bins \
    && bash deploy/dist.sh --out /dist ${DIST_FLAGS} \
    && mv /dist/iob-*-linux-x86_64 /opt-iob

FROM ${RUNTIME}
# libgomp comes in the install's lib/; ca-certificates for TLS to learners.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /opt-iob /opt/iob
ENV PATH=/opt/iob/bin:$PATH
WORKDIR /opt/iob
# gRPC: the learner's default port.
EXPOSE 50051
ENTRYPOINT ["iob"]
CMD ["--help"]

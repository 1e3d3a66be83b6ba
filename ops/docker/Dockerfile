# syntax=docker/dockerfile:1
# The image the Kubernetes manifests (ops/k8s/) run: the `pickfleet` binary, libtorch's shared
# libraries from the torch==2.13.0 wheel (as ops/scripts/setup-torch.sh installs it), config/ and
# the shipped models (the CODs file must be the same on every host: every pod has this one).
#
#   image: pickfleet:0.1.0
#   docker build -f ops/docker/Dockerfile -t pickfleet:0.1.0 .      (from the repository root)
#
# The default wheel is the CUDA build (~4 GB of libraries: the learner uses a GPU where the pod
# has one). For a CPU-only image (well under 1 GB of libraries; the learner then trains on CPU):
#   --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
# Not built by the tests (the development machine has no Docker daemon): docs/cluster.md says
# what they check instead (every COPY source exists, `cargo metadata --locked --offline` resolves
# in a copy of exactly what the build stage copies, the manifests name the image above, the
# Rust and torch versions match the repository's).

ARG TORCH_VERSION=2.13.0

# The Rust toolchain: at least every locked crate's rust-version (iceoryx2 0.10 needs 1.89).
FROM rust:1.95-bookworm AS build
ARG TORCH_VERSION
ARG TORCH_INDEX_URL=https://pypi.org/simple
# python3-venv: the torch wheel tch builds against; clang/libclang-dev: bindgen (iceoryx2).
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv clang libclang-dev \
 && rm -rf /var/lib/apt/lists/*
# tch builds against the wheel's libtorch (LIBTORCH_USE_PYTORCH=1 inside the venv, as
# ops/scripts/env.sh does). The binary gets an rpath to the wheel's torch/lib
# (common/torch-rpath, every torch crate's build script); the runtime stage puts the libraries
# at the same path, so no LD_LIBRARY_PATH is needed. Debian bookworm's python3 is 3.11.
ENV VIRTUAL_ENV=/opt/torch \
    PATH=/opt/torch/bin:$PATH \
    LIBTORCH_USE_PYTORCH=1 \
    TORCH_LIB=/opt/torch/lib/python3.11/site-packages/torch/lib
# The CPU wheel has no nvidia/ folder: an empty one keeps the runtime stage's COPY valid.
RUN python3 -m venv /opt/torch \
 && /opt/torch/bin/pip install --no-cache-dir --index-url "$TORCH_INDEX_URL" "torch==${TORCH_VERSION}" \
 && test -f "$TORCH_LIB/libtorch_cpu.so" \
 && mkdir -p /opt/torch/lib/python3.11/site-packages/nvidia
WORKDIR /src
COPY Cargo.toml Cargo.lock rustfmt.toml ./
# Cargo.toml's [patch.crates-io] builds zenoh-link-tls from here (third_party/README.md).
COPY third_party third_party
COPY common common
COPY actor actor
COPY learner learner
COPY ops ops
COPY tests tests
COPY config config
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p pickfleet --bin pickfleet \
 && cp target/release/pickfleet /usr/local/bin/pickfleet

FROM debian:bookworm-slim
# libstdc++ and libgcc come with the base image, libgomp with the wheel; ca-certificates for
# nothing but good manners (the fleet's TLS trusts only its own CA, mounted from a Secret).
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --uid 10001 --user-group --no-create-home --home-dir /opt/pickfleet pickfleet
# libtorch (libtorch_cpu, libc10, libgomp, …; libtorch_cuda, which the learner loads at run time
# when it finds a GPU) and the CUDA libraries libtorch loads through its own rpath
# ($ORIGIN/../../nvidia/…: the CUDA wheel's libtorch_cpu itself needs libcudart and libcupti).
COPY --from=build /opt/torch/lib/python3.11/site-packages/torch/lib /opt/torch/lib/python3.11/site-packages/torch/lib
COPY --from=build /opt/torch/lib/python3.11/site-packages/nvidia /opt/torch/lib/python3.11/site-packages/nvidia
COPY --from=build /usr/local/bin/pickfleet /usr/local/bin/pickfleet
# The working directory holds config/ and models/, so the defaults' relative paths
# (policy.cods_weights = models/cods-rgbd-128/weights.safetensors) resolve as in a clone.
# Nothing is written here: the learner writes to its volume (checkpoint.dir).
WORKDIR /opt/pickfleet
COPY config config
COPY models models
USER 10001:10001
# zenoh (learner), metrics: learner 9450, actor i 9451 + i, evaluator i 9467 + i
EXPOSE 7447 9450 9451 9467
ENTRYPOINT ["pickfleet"]
CMD ["--help"]

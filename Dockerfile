# syntax=docker/dockerfile:1
# The edpc_ray image: `python -m edpc_ray.main` on a Ray cluster node (Ray cluster launcher, KubeRay) or alone.
# The Python environment is built the way .ci/run builds it, through the committed lock (requirements.lock): a venv,
# `pip install -c requirements.lock torch==2.13.0`, then `pip install -c requirements.lock -e ".[test]"`, so the image
# runs the exact versions CI tested (its Ray is the rayVersion of cluster/*.yaml) and can run the test suite itself.
#
#   docker build -t edpc-ray:0.1.0 .
#   docker run --rm edpc-ray:0.1.0                       # the smoke config, on a local Ray inside the container
#
# torch: PyPI's Linux x86_64 torch==2.13.0 wheel is a CUDA build that brings its CUDA runtime along (pip's nvidia-*
# packages), so the default image also runs on GPU nodes; the host needs only the NVIDIA driver. Pick another build
# with TORCH_SPEC, whose words go to pip as they are:
#   CPU only (much smaller):  --build-arg TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
#   a given CUDA:             --build-arg TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128"
# BASE_IMAGE: any Debian/Ubuntu image; one without Python gets python3 from apt (Ubuntu 24.04: 3.12), e.g.
#   --build-arg BASE_IMAGE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu24.04
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ARG TORCH_SPEC=torch==2.13.0

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# rsync and ssh: the Ray cluster launcher copies files into the container with `rsync -e 'docker exec'`, and the
# head's autoscaler reaches worker nodes over ssh. wget: KubeRay's default readiness and liveness probes run it.
# Debian's package versions are pinned by the base image's release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates openssh-client rsync wget \
    && if ! python3 -c "import ensurepip" 2>/dev/null; then \
        apt-get install -y --no-install-recommends python3 python3-venv; \
    fi \
    && rm -rf /var/lib/apt/lists/*

# User `ray`, uid 1000 (the cluster launcher's and KubeRay's convention): the launcher copies its files into ~ and
# mounts the cluster's auth token at ~/.ray/auth_token. Ubuntu bases already have a uid-1000 user: it goes.
# Login shells (the launcher runs `bash --login`) reset PATH from /etc/profile, hence the profile.d line.
RUN if getent passwd 1000 >/dev/null; then userdel --remove "$(getent passwd 1000 | cut -d: -f1)"; fi \
    && useradd --create-home --uid 1000 --shell /bin/bash ray \
    && install -d -o ray -g ray -m 700 /home/ray/.ray \
    && install -d -o ray -g ray /opt/venv /app \
    && echo "export PATH=/opt/venv/bin:\$PATH" > /etc/profile.d/edpc-venv.sh

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Numeric, so that Kubernetes' runAsNonRoot can verify it.
USER 1000:1000
WORKDIR /app

# The venv is ray's own, so `pip install` in the cluster's setup commands works without root. torch first (its own
# layer: the largest, and it changes least), then the project with its extras, as in .ci/run. TORCH_SPEC is split
# into words on purpose (it may carry --index-url); its default pins the version.
# hadolint ignore=SC2086,DL3013
COPY --chown=1000:1000 requirements.lock /app/
RUN python3 -m venv /opt/venv \
    && pip install -c requirements.lock ${TORCH_SPEC}

COPY --chown=1000:1000 . /app
RUN pip install -c requirements.lock -e ".[test]"

# The smoke config's first step, without Ray: validates the config and trains one tiny step of one individual.
HEALTHCHECK --interval=10m --timeout=3m --start-period=1m --retries=2 \
    CMD ["python", "-m", "edpc_ray.main", "check", "--config", "configs/smoke.yaml"]

# The cluster launcher starts the container with `bash`, KubeRay with its own `ray start`: this is only the default.
CMD ["python", "-m", "edpc_ray.main", "train", "--config", "configs/smoke.yaml"]

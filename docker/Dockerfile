# One image for every part of mfrl-falsify: simulator services (mfrl-sim) and the learner
# (mfrl-learner). The Zenoh router comes from the eclipse/zenoh image (compose.yaml), or from
# this image's `mfrl-sim router` where that image cannot be pulled (compose.router-local.yaml).
#
#   docker build -f docker/Dockerfile -t mfrl-falsify .        (from the repository root)
#
# BASE_IMAGE: any Debian-like image with Python 3.11+ and its venv module, e.g. a local
# `debootstrap` of bookworm imported with `docker import` (docker/smoke-test.sh makes one
# when python:3.11-slim cannot be pulled). A CA bundle placed at docker/certs/host-ca.crt
# is used by pip during the build (behind a TLS-intercepting proxy); the folder is
# otherwise empty.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PATH=/opt/venv/bin:$PATH
WORKDIR /opt/mfrl
COPY docker/certs /tmp/certs
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY services ./services
COPY learner ./learner
COPY examples ./examples
# A venv: Debian's own python3 refuses system-wide pip installs (PEP 668).
RUN if [ -f /tmp/certs/host-ca.crt ]; then export PIP_CERT=/tmp/certs/host-ca.crt; fi \
    && python3 -m venv /opt/venv && pip install --no-cache-dir '.[gym]' && rm -rf /tmp/certs \
    && useradd --create-home --uid 1000 mfrl && mkdir -p /results && chown mfrl /results
USER mfrl
# No default command: compose.yaml says which service a container runs.
CMD ["mfrl-sim", "--help"]

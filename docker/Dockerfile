# One image for every part of mfrl-falsify: simulator services (mfrl-sim) and the learner
# daemon (mfrl-learner). The Zenoh router comes from the eclipse/zenoh image (compose.yaml).
#
#   docker build -f docker/Dockerfile -t mfrl-falsify .        (from the repository root)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/mfrl
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY services ./services
COPY learner ./learner
COPY examples ./examples
RUN pip install --no-cache-dir '.[gym]' && useradd --create-home --uid 1000 mfrl \
    && mkdir -p /results && chown mfrl /results
USER mfrl
# No default command: compose.yaml says which service a container runs.
CMD ["mfrl-sim", "--help"]

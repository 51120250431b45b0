# One image for the world and the agents of a distributed run (compose.yaml).
# Users: `docker compose up --build` (base python:3.11-slim, packages from PyPI).
# CI (.ci/compose_test.sh): BASE = a debootstrapped Debian bookworm with python3 + python3-venv, and
# PIP_INSTALL_ARGS="--no-index --find-links /wheels" with the wheels downloaded to docker/wheels/.
ARG BASE=python:3.11-slim
FROM ${BASE}
ARG PIP_INSTALL_ARGS=""
ENV PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
COPY docker/wheels/ /wheels/
COPY docker/requirements.txt /app/docker/requirements.txt
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/pip install -q ${PIP_INSTALL_ARGS} -r /app/docker/requirements.txt
COPY pyproject.toml README.md /app/
COPY bus_schemas /app/bus_schemas
COPY agent /app/agent
COPY world /app/world
COPY daa /app/daa
RUN /opt/venv/bin/pip install -q ${PIP_INSTALL_ARGS} --no-deps /app && rm -rf /wheels
# compile the MPC fast path's loops into Numba's cache now, not in every container's first step
RUN /opt/venv/bin/python -c "from agent.sqp import warm_up_kernels; warm_up_kernels()"
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /app
# daa-world or daa-agent, with their options: see compose.yaml
CMD ["daa-world", "--help"]

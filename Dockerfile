# One image for every swarmlight service (compose.yaml starts each as `swarmlight service NAME` / `swarmlight record`).
# The bus endpoints come from the environment: SWARM_MODE, SWARM_CONNECT, SWARM_LISTEN, SWARM_MULTICAST,
# SWARM_ZENOH_CONFIG (see swarmlight/bus.py).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
# The project is installed in place (editable): the config, message schemas and services are read from /app.
COPY pyproject.toml README.md ./
COPY swarmlight ./swarmlight
COPY services ./services
COPY schemas ./schemas
COPY config ./config
RUN pip install -e . && swarmlight --help > /dev/null

# Runs as root so that the bind-mounted ./recordings is writable whoever owns it on the host.
RUN mkdir -p /recordings /calib
CMD ["swarmlight", "--help"]

# One image for the three SITL processes: plant-server, flightsw and arc-bridge.
# The build context is the repository root:
#   docker build -f docker/Dockerfile -t arc-sitl .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

# Only what the package needs, so local runs/ and caches never end up in the image.
WORKDIR /opt/arc-sitl
COPY pyproject.toml README.md ./
COPY bridge ./bridge
COPY flightsw ./flightsw
COPY plant_server ./plant_server

# /secrets/<node>: the mount points of the nodes' secrets volumes (compose.yaml). A new named
# volume takes its mount point's owner and mode, so these are arc's and private.
RUN pip install --no-cache-dir . \
    && useradd --create-home --uid 10001 --shell /usr/sbin/nologin arc \
    && mkdir /runs \
    && chown arc:arc /runs \
    && mkdir -p /secrets/plant-server /secrets/flightsw /secrets/arc-bridge \
    && chown -R arc:arc /secrets \
    && chmod -R 700 /secrets

USER arc
WORKDIR /runs

# docker/compose.yaml gives each service its own command; this default only prints usage.
CMD ["arc-sitl", "--help"]

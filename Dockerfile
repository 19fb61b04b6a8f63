# One image for every service of docker-compose.yml: the sensor node, the base
# station, the netem proxy and the Rerun web viewer (the `rerun` binary ships with
# rerun-sdk).
#
# BASE: any image with Python 3.11 and its venv module: the default, or Debian
# bookworm's python3 + python3-venv (the compose test builds one with debootstrap).
ARG BASE=python:3.11-slim
FROM ${BASE}
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/wsn-ugv PATH=/opt/wsn-ugv/bin:$PATH
RUN python3 -m venv /opt/wsn-ugv
# Optional wheels built on the host, for a build without network (README, "docker
# compose"): the third-party ones in wheelhouse/ (a layer that stays cached while the
# project changes), the project's own in wheelhouse/project/. Without them pip installs
# from the index. (pyproject.toml is there so that each COPY matches a file.)
COPY pyproject.toml wheelhouse/*.whl /wheelhouse/
RUN if ls /wheelhouse/*.whl >/dev/null 2>&1; then pip install --no-index /wheelhouse/*.whl; fi
WORKDIR /app
COPY pyproject.toml README.md ./
COPY common ./common
COPY sensor_node ./sensor_node
COPY base_station ./base_station
COPY netem ./netem
COPY wsn_io ./wsn_io
COPY wsn_ugv ./wsn_ugv
COPY pyproject.toml wheelhouse/project/*.whl /wheelhouse/project/
# The viewer collects anonymous usage data by default; a demo image should not.
RUN if ls /wheelhouse/project/*.whl >/dev/null 2>&1; then \
        pip install --no-index --no-deps /wheelhouse/project/*.whl; \
    else pip install .; fi \
    && mkdir -p /runs && rerun analytics disable
WORKDIR /runs
CMD ["wsn-ugv", "--help"]

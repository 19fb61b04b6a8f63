# One image for every service of docker-compose.yml: the sensor node, the base
# station, the netem proxy and the Rerun web viewer (the `rerun` binary ships with
# rerun-sdk).
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY common ./common
COPY sensor_node ./sensor_node
COPY base_station ./base_station
COPY netem ./netem
# The viewer collects anonymous usage data by default; a demo image should not.
RUN pip install . && mkdir -p /runs && rerun analytics disable
WORKDIR /runs
CMD ["wsn-ugv", "--help"]

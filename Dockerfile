# teleop-vpm: one image for the three nodes (teleop slave | netem | master).
#   make image                          (wheelhouse from the host + this build; an offline Debian base when
#                                        python:3.11-slim cannot be pulled: docker/build_image.py)
#   docker build -t teleop-vpm .        (with a package index, or with wheelhouse/ present)
#   docker compose up                   (compose.yaml: slave, netem, master; the demo's defaults)
# BASE: any image with python3 3.11 and its venv module (python:3.11-slim, or Debian bookworm with python3-venv).
ARG BASE=python:3.11-slim

FROM ${BASE} AS build
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3 -m venv /opt/teleop
ENV PATH=/opt/teleop/bin:$PATH
WORKDIR /app
# the optional wheelhouse (pip wheel -w wheelhouse . setuptools wheel, on a host with the same Python): the glob
# matches nothing when there is none (pyproject.toml keeps the COPY valid); with one, nothing comes from an index
COPY pyproject.toml wheelhouse* /tmp/wheelhouse/
# the dependencies first, in their own layer: a change of the sources alone reinstalls only the project
RUN deps=$(ls /tmp/wheelhouse/*.whl 2> /dev/null | grep -v '/teleop_vpm-') || exit 0; \
    pip install --no-index --find-links /tmp/wheelhouse $deps
COPY pyproject.toml README.md ./
COPY common ./common
COPY master ./master
COPY slave ./slave
COPY netem ./netem
RUN if ls /tmp/wheelhouse/*.whl > /dev/null 2>&1; then \
      pip install --no-index --find-links /tmp/wheelhouse . ; \
    else pip install . ; fi \
 && teleop --help > /dev/null

FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PATH=/opt/teleop/bin:$PATH
COPY --from=build /opt/teleop /opt/teleop
WORKDIR /out
RUN teleop --help > /dev/null

# Zenoh endpoints used by compose.yaml: the slave listens on 7447, netem's master side on 7448
EXPOSE 7447 7448
# the nodes stop cleanly on SIGINT or SIGTERM (the slave switches its motor off)
STOPSIGNAL SIGINT
ENTRYPOINT ["teleop"]
CMD ["--help"]

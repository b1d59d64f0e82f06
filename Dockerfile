# teleop-vpm: one image for the three nodes (teleop slave | netem | master).
#   make image                          (wheelhouse and the project's wheel from the host + this build; an offline
#                                        Debian base when python:3.11-slim cannot be pulled: docker/build_image.py)
#   docker build -t teleop-vpm .        (with a package index, or with wheelhouse/ present; a dist/*.whl left from
#                                        an earlier make image is installed instead of the sources: make image
#                                        rebuilds it, a plain docker build does not - remove dist/ first)
#   docker compose up                   (compose.yaml: slave, netem, master; the demo's defaults)
# BASE: any image with python3 3.11 and its venv module (python:3.11-slim, or Debian bookworm with python3-venv).
# One stage (the classic builder has no build mounts): a second stage copying /opt/teleop over cost 10-15 s of
# layer copying per build for ~125 MB saved (the wheelhouse layer); docs/performance.md.
ARG BASE=python:3.11-slim

FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/teleop/bin:$PATH
RUN python3 -m venv --without-pip /opt/teleop
WORKDIR /app
# the optional wheelhouse (the dependencies and pip, `pip wheel -w wheelhouse . pip`, on a host with the same
# Python): the glob matches nothing when there is none (pyproject.toml keeps the COPY valid); with one, nothing
# comes from an index. Its own layer, before the sources: a change of the sources alone reinstalls only the project.
COPY pyproject.toml wheelhouse* /tmp/wheelhouse/
# pip from the wheelhouse (run from its own wheel), else ensurepip; then the dependencies. --no-compile: no .pyc
# written at build time (~10 s here; PYTHONDONTWRITEBYTECODE: the nodes compile in memory, +0.2-0.4 s a start)
RUN pipwhl=$(ls /tmp/wheelhouse/pip-*.whl 2> /dev/null | head -n 1); \
    if [ -n "$pipwhl" ]; then python "$pipwhl/pip" install --quiet --no-compile --no-index "$pipwhl"; \
    else python -m ensurepip; fi \
 && { deps=$(ls /tmp/wheelhouse/*.whl 2> /dev/null | grep -v -e '/teleop_vpm-' -e '/pip-') || exit 0; \
      python -m pip install --no-compile --no-index --find-links /tmp/wheelhouse $deps; }
COPY pyproject.toml README.md ./
COPY common ./common
COPY master ./master
COPY slave ./slave
COPY netem ./netem
# the project: its wheel built from these sources on the host (dist/, as build_image.py makes it: no build
# back-end in the image; or one in the wheelhouse), else built here from the sources (from the wheelhouse's
# setuptools, or an index)
COPY pyproject.toml dist* /tmp/dist/
RUN own=$(ls /tmp/dist/teleop_vpm-*.whl /tmp/wheelhouse/teleop_vpm-*.whl 2> /dev/null | head -n 1); \
    if [ -n "$own" ]; then python -m pip install --no-compile --no-index --find-links /tmp/wheelhouse "$own"; \
    elif ls /tmp/wheelhouse/*.whl > /dev/null 2>&1; then \
      python -m pip install --no-compile --no-index --find-links /tmp/wheelhouse . ; \
    else python -m pip install . ; fi \
 && teleop --help > /dev/null
WORKDIR /out

# Zenoh endpoints used by compose.yaml: the slave listens on 7447, netem's master side on 7448
EXPOSE 7447 7448
# the nodes stop cleanly on SIGINT or SIGTERM (the slave switches its motor off)
STOPSIGNAL SIGINT
ENTRYPOINT ["teleop"]
CMD ["--help"]

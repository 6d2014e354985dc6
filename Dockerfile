# One image for every of2 service: `of2 router …`, `of2 serve sim|controller|recorder …`.
#
#   docker build -t of2 .                                                   # python:3.11-slim
#   docker build --build-arg BASE_IMAGE=of2-base:bookworm-python -t of2 .   # local base
#
# BASE_IMAGE is any Debian-like image with python3 (>= 3.11) that has the venv module;
# nothing is installed with apt. No `# syntax=` line, no RUN --mount, no heredocs: this
# builds with the legacy builder, with BuildKit, with Debian's docker-compose 1.29 and with
# docker compose v2.
#
# Package access on machines that reach PyPI only through a mirror or a TLS-inspecting
# proxy: put a pip.conf in .pip-build/ of the build context, with the CA bundle beside it
# as ca.pem and `cert = /tmp/pip-build/ca.pem` in the pip.conf (tests/test_docker.py
# writes both from the host's pip configuration). They reach the `deps` stage only: the
# final image holds neither, and its history names neither.
ARG BASE_IMAGE=python:3.11-slim

# ---- deps: a venv with the project's dependencies (the only step that downloads)
FROM ${BASE_IMAGE} AS deps
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_ROOT_USER_ACTION=ignore \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_CONFIG_FILE=/tmp/pip-build/pip.conf
# The glob makes .pip-build/ optional (pyproject.toml always exists, so COPY has a source).
COPY pyproject.toml constraints.txt .pip-buil[d] /tmp/pip-build/
# From pyproject.toml alone (tomllib: Python 3.11), so a code change reuses this layer; every
# version from constraints.txt, as the README's commands install them (docs/reproducibility.md).
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/pip install --upgrade pip 'setuptools>=68' wheel \
 && /opt/venv/bin/python -c 'import sys, tomllib; print("\n".join(tomllib.load(open(sys.argv[1], "rb"))["project"]["dependencies"]))' \
        /tmp/pip-build/pyproject.toml > /tmp/requirements.txt \
 && /opt/venv/bin/pip install -c /tmp/pip-build/constraints.txt -r /tmp/requirements.txt

# ---- the image
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="of2" \
      org.opencontainers.image.description="OF² tracking control services (sim, controller, recorder, Zenoh router)"
ENV PATH=/opt/venv/bin:$PATH \
    OF2_SCHEMAS_DIR=/opt/of2/schemas \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/opt/of2/numba-cache
RUN groupadd --gid 10001 of2 \
 && useradd --uid 10001 --gid 10001 --home-dir /home/of2 --create-home --shell /usr/sbin/nologin of2 \
 && mkdir -p /data \
 && chown 10001:10001 /data
COPY --from=deps /opt/venv /opt/venv
# The project itself, non-editable, offline: its dependencies are all in the venv already.
# Importing services.sim.physics compiles the sim's numba kernels (of2/jit.py) into
# NUMBA_CACHE_DIR, so containers start warm; the cache stays writable for any user (OF2_UID),
# who adds an entry if the host's CPU differs from the build machine's.
COPY pyproject.toml README.m[d] /tmp/of2-src/
COPY of2/ /tmp/of2-src/of2/
COPY services/ /tmp/of2-src/services/
COPY of2tools/ /tmp/of2-src/of2tools/
COPY schemas/ /opt/of2/schemas/
RUN cd /tmp/of2-src \
 && pip install --no-index --no-deps --no-build-isolation --no-cache-dir . \
 && cd / && rm -rf /tmp/of2-src \
 && python -c 'import zenoh, mujoco, mcap, of2tools.cli, services, services.sim.physics' \
 && chmod -R a+rwX /opt/of2/numba-cache
USER 10001:10001
WORKDIR /data
# Recordings go here: mount a volume or a host folder (compose: OF2_RECORDINGS, default
# the named volume `recordings`).
VOLUME /data
EXPOSE 7447
ENTRYPOINT ["of2"]
CMD ["--help"]

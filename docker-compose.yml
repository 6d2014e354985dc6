# The of2 stack: a Zenoh router and the sim, controller and recorder services in client
# mode, connected to it. Works with `docker compose` (v2) and Debian's `docker-compose`
# (1.29): no `version:` key (v1.29 then reads the Compose Specification, v2 warns on one),
# and nothing newer than both know (no start_interval, no pull_policy, no `develop`).
#
#   mkdir -p runs
#   OF2_RECORDINGS=./runs OF2_UID=$(id -u) OF2_GID=$(id -g) docker compose up -d --build
#   of2 trial tracking --connect tcp/127.0.0.1:7447 --duration 10 --out runs
#   docker compose down
#
# `of2 trial` reads the recording back, so its --out must be the folder the recorder writes
# to: bind-mount it with OF2_RECORDINGS (a host path; create it first, writable by
# OF2_UID). Without OF2_RECORDINGS, recordings go to the named volume `recordings`.
#
# Variables: OF2_IMAGE (image name, default of2:latest), OF2_BASE_IMAGE (build base,
# default python:3.11-slim), OF2_ROUTER_PORT (host port on 127.0.0.1, default 7447),
# OF2_RECORDINGS (volume name or host folder for /data, default recordings),
# OF2_UID / OF2_GID (the recorder's user, default 10001, the image's non-root user).
x-of2-service: &of2-service
  image: ${OF2_IMAGE:-of2:latest}
  init: true
  restart: unless-stopped
  depends_on:
    router:
      condition: service_healthy

x-of2-health: &of2-health
  interval: 5s
  timeout: 10s
  retries: 24
  start_period: 10s

services:
  router:
    image: ${OF2_IMAGE:-of2:latest}
    build:
      context: .
      args:
        BASE_IMAGE: ${OF2_BASE_IMAGE:-python:3.11-slim}
    init: true
    restart: unless-stopped
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      # localhost only: the host's `of2 trial … --connect tcp/127.0.0.1:7447` drives the stack
      - "127.0.0.1:${OF2_ROUTER_PORT:-7447}:7447"
    healthcheck:
      # healthy once the router accepts TCP connections on its Zenoh port
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 5).close()"]
      <<: *of2-health

  sim:
    <<: *of2-service
    command: ["serve", "sim", "--mode", "client", "--connect", "tcp/router:7447"]
    healthcheck:
      # healthy once the service's liveliness token (alive/sim) is up
      test: ["CMD", "of2", "status", "--connect", "tcp/router:7447", "--service", "sim"]
      <<: *of2-health

  controller:
    <<: *of2-service
    command: ["serve", "controller", "--mode", "client", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "of2", "status", "--connect", "tcp/router:7447", "--service", "controller"]
      <<: *of2-health

  recorder:
    <<: *of2-service
    command: ["serve", "recorder", "--mode", "client", "--connect", "tcp/router:7447", "--out", "/data"]
    user: "${OF2_UID:-10001}:${OF2_GID:-10001}"
    volumes:
      - "${OF2_RECORDINGS:-recordings}:/data"
    # time to finish the MCAP file (summary, footer) on `docker compose stop/down`
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "of2", "status", "--connect", "tcp/router:7447", "--service", "recorder"]
      <<: *of2-health

volumes:
  recordings:

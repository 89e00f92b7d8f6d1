# The a3cqp stack, docker-compose style. `a3cqp up` reads this file without Docker: it starts the
# services in depends_on order, waits for each one's liveliness token (x-a3cqp.liveliness, default
# the service name), restarts by `restart` with deploy.restart_policy's delay doubling each time,
# and stops everything in reverse order on Ctrl-C / SIGTERM / `a3cqp down`.
# ${VAR:-default} are set with `a3cqp up --set VAR=value`.
#
# The same file is a Docker Compose file (image built by deploy/Dockerfile, which runs
# deploy/install.sh); the container-only settings (endpoints, agents y..rz) are in
# deploy/compose.docker.yaml:
#   docker-compose -f deploy/compose.yaml -f deploy/compose.docker.yaml up --build
# Do not put A3CQP_CONNECT / A3CQP_LISTEN here: `a3cqp up` applies `environment` over its own.
# No top-level `name:` (Debian's docker-compose 1.29 rejects it): pass `-p a3cqp`.
#
# CPU: `cpu_shares` (Compose's relative CPU weight, default 1024) lowers what is not the 1 kHz loop,
# so that on a loaded machine the simulator, the controller, the router and the agents get the CPU
# first; `a3cqp up` applies it as the nice value of the same weight ratio (512: nice 3, 256: nice 6).
#
# Hosts: x-a3cqp.host puts each service in a host group, for a stack spread over machines
# (`a3cqp up --hosts robot` on the robot PC, `a3cqp up --hosts edge --connect tcp/<robot-pc>:7447`
# elsewhere; see the README's "Several machines"). `robot` holds the 1 kHz loop (router, sim,
# controller: keep them on one host), `edge` what talks at 100 Hz or less. A dependency on the
# other host is not started: `a3cqp up` waits for its liveliness token over the bus. Docker
# Compose ignores x- fields.

x-service: &service
  image: a3cqp:latest
  build: {context: .., dockerfile: deploy/Dockerfile}
  # The image's entrypoint is the venv's a3cqp; commands here start with `a3cqp` (as `a3cqp up`
  # runs them), so containers run them through env (the venv is on the image's PATH).
  entrypoint: ["env"]
  restart: on-failure
  deploy:
    restart_policy: {condition: on-failure, delay: 1s, max_attempts: 5}
  environment:
    A3CQP_ROBOT: ${ROBOT:-panda}

services:
  router:
    <<: *service
    x-a3cqp: {host: robot}
    command: ["a3cqp", "router"]
    ports: ["7447:7447"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "router"]
      start_period: 20s

  sim:
    <<: *service
    x-a3cqp: {host: robot}
    command: ["a3cqp", "sim", "--scene", "${SCENE:-peg_in_hole}"]
    depends_on: {router: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "sim"]
      start_period: 60s

  controller:
    <<: *service
    x-a3cqp: {host: robot}
    command: ["a3cqp", "controller"]
    depends_on: {sim: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "controller"]
      start_period: 60s

  agents:
    <<: *service
    command: ["a3cqp", "agent", "--axis", "${AXIS:-x}"]
    depends_on: {controller: {condition: service_healthy}}
    x-a3cqp:
      host: edge
      replicas: {AXIS: [x, y, z, rx, ry, rz]}
      liveliness: agent-${AXIS:-x}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "agent-x"]
      start_period: 60s

  job:
    <<: *service
    cpu_shares: 512
    x-a3cqp: {host: edge}
    command: ["a3cqp", "job", "${JOB:-peg-in-hole}", "--cycles", "${CYCLES:-0}"]
    depends_on: {agents: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "job"]
      start_period: 60s

  operator:
    <<: *service
    cpu_shares: 512
    x-a3cqp: {host: edge}
    # The operator's hand on link 7: `disengage` pulls each inserted peg out (the paper's Fig. 7);
    # `--set OPERATOR=relocate3` relocates the polisher three times (Fig. 8).
    command: ["a3cqp", "operator", "${OPERATOR:-disengage}"]
    depends_on: {job: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "operator"]
      start_period: 60s

  dashboard:
    <<: *service
    cpu_shares: 256
    x-a3cqp: {host: edge}
    command: ["a3cqp", "dashboard", "--port", "${DASHBOARD_PORT:-8080}"]
    depends_on: {router: {condition: service_healthy}}
    ports: ["8080:8080"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "dashboard"]
      start_period: 60s

  recorder:
    <<: *service
    cpu_shares: 256
    x-a3cqp: {host: edge}
    # RECORD_KEYS: what to record under a3cqp/<robot>/ (default all). Across hosts, see the
    # README ("Several machines"): a subscriber of the 1 kHz keys behind a stalled link stalls them.
    command: ["a3cqp", "record", "${RECORDING:-runs/recording.mcap}",
              "--keys", "a3cqp/${ROBOT:-panda}/${RECORD_KEYS:-**}"]
    depends_on: {router: {condition: service_healthy}}
    profiles: [record]
    volumes: ["../runs:/opt/a3cqp/runs"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "recorder"]
      start_period: 30s

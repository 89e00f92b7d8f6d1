# The secured stack: deploy/compose.yaml with one identity per process, mutual TLS to the router
# and the router's access control (docs/security.md). Every service runs as a Zenoh *client*
# (A3CQP_MODE=client), so that all traffic goes through the router and its rules: peers would
# link directly and bypass them.
#
#   a3cqp secure init                                   # CA + identities + router config in runs/secure
#   A3CQP_IDENTITY=runs/secure/panda/monitor \
#     a3cqp up -f deploy/compose.secure.yaml --router tls/127.0.0.1:7447
#
# Each service gets only the *path* of its own identity folder (A3CQP_IDENTITY): its key (or its
# password, `a3cqp secure init --auth password`, with --router tcp/...) stays in a 0600 file that
# the service reads itself; no secret is in any environment or command line. The launcher's own
# session and the `a3cqp alive` checks use the monitor identity (watches, publishes nothing); the
# launcher never hands its identity to a service. With several robots on one router, run one
# stack per robot (--set ROBOT=ur5 and `a3cqp secure init --robot panda --robot ur5`).
# For `a3cqp up` (services as processes of one user); not set up for Docker.

x-service: &service
  image: a3cqp:latest
  restart: on-failure
  deploy:
    restart_policy: {condition: on-failure, delay: 1s, max_attempts: 5}

services:
  router:
    <<: *service
    command: ["a3cqp", "router", "--access", "${SECURE_DIR:-runs/secure}/router/access.json"]
    environment: {A3CQP_ROBOT: "${ROBOT:-panda}"}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "router"]
      start_period: 20s

  sim:
    <<: *service
    command: ["a3cqp", "sim", "--scene", "${SCENE:-peg_in_hole}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/sim"
    depends_on: {router: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "sim"]
      start_period: 60s

  controller:
    <<: *service
    command: ["a3cqp", "controller"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/controller"
    depends_on: {sim: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "controller"]
      start_period: 60s

  agents:
    <<: *service
    command: ["a3cqp", "agent", "--axis", "${AXIS}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/agent-${AXIS}"
    depends_on: {controller: {condition: service_healthy}}
    x-a3cqp:
      replicas: {AXIS: [x, y, z, rx, ry, rz]}
      liveliness: agent-${AXIS}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "agent-x"]
      start_period: 60s

  job:
    <<: *service
    cpu_shares: 512   # as in compose.yaml
    command: ["a3cqp", "job", "${JOB:-peg-in-hole}", "--cycles", "${CYCLES:-0}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/job"
    depends_on: {agents: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "job"]
      start_period: 60s

  dashboard:
    <<: *service
    cpu_shares: 256   # as in compose.yaml
    # Beyond loopback (--set DASHBOARD_HOST=0.0.0.0) the controls need the token in
    # ${SECURE_DIR}/<robot>/dashboard/dashboard-token; without it the page is read-only.
    command: ["a3cqp", "dashboard", "--port", "${DASHBOARD_PORT:-8080}",
              "--host", "${DASHBOARD_HOST:-127.0.0.1}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/dashboard"
    depends_on: {router: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "dashboard"]
      start_period: 60s

  operator:
    <<: *service
    command: ["a3cqp", "operator", "${OPERATOR:-disengage}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/operator"
    depends_on: {sim: {condition: service_healthy}}
    profiles: [operator]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "operator"]
      start_period: 60s

  recorder:
    <<: *service
    cpu_shares: 256   # as in compose.yaml
    # records a3cqp/<robot>/** but truth/*, which only evaluation may read
    command: ["a3cqp", "record", "${RECORDING:-runs/recording.mcap}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_IDENTITY: "${SECURE_DIR:-runs/secure}/${ROBOT:-panda}/recorder"
    depends_on: {router: {condition: service_healthy}}
    profiles: [record]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "recorder"]
      start_period: 30s

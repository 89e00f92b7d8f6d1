# The secured stack: deploy/compose.yaml with Zenoh user/password authentication and access control
# on the router. Every service runs as a Zenoh *client* (A3CQP_MODE=client), so that all
# traffic goes through the router and its ACL: peers would link directly and bypass it.
#
#   python deploy/secure/secure_config.py --out runs/secure       # fresh passwords, never committed
#   set -a; . runs/secure/secure.env; set +a                       # A3CQP_PASSWORD_<ROLE>, SECURE_DIR
#   A3CQP_MODE=client A3CQP_USER=a3cqp-monitor A3CQP_PASSWORD=$A3CQP_PASSWORD_MONITOR \
#     a3cqp up -f deploy/compose.secure.yaml --set SECURE_DIR=$SECURE_DIR \
#       --set A3CQP_PASSWORD_SIM=$A3CQP_PASSWORD_SIM ...   (one --set per role, see secure.env)
#
# The launcher's own session and the `a3cqp alive` health checks use the monitor role (may watch,
# may not publish). Known limit: `--set` variables reach every service's environment, so each
# service can read the other roles' passwords; a per-service secret file is not implemented yet.

x-service: &service
  image: a3cqp:latest
  restart: on-failure
  deploy:
    restart_policy: {condition: on-failure, delay: 1s, max_attempts: 5}

services:
  router:
    <<: *service
    command: ["a3cqp", "router", "--access", "${SECURE_DIR:-runs/secure}/access.json"]
    environment: {A3CQP_ROBOT: "${ROBOT:-panda}"}
    ports: ["7447:7447"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "router"]
      start_period: 20s

  sim:
    <<: *service
    command: ["a3cqp", "sim", "--scene", "${SCENE:-peg_in_hole}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_USER: a3cqp-sim
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_SIM}"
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
      A3CQP_USER: a3cqp-controller
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_CONTROLLER}"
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
      A3CQP_USER: a3cqp-agents
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_AGENTS}"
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
      A3CQP_USER: a3cqp-job
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_JOB}"
    depends_on: {agents: {condition: service_healthy}}
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "job"]
      start_period: 60s

  dashboard:
    <<: *service
    cpu_shares: 256   # as in compose.yaml
    command: ["a3cqp", "dashboard", "--port", "${DASHBOARD_PORT:-8080}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_USER: a3cqp-dashboard
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_DASHBOARD}"
    depends_on: {router: {condition: service_healthy}}
    ports: ["8080:8080"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "dashboard"]
      start_period: 60s

  operator:
    <<: *service
    command: ["a3cqp", "operator", "${SCENARIO:-relocate}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_USER: a3cqp-operator
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_OPERATOR}"
    depends_on: {sim: {condition: service_healthy}}
    profiles: [operator]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "operator"]
      start_period: 60s

  recorder:
    <<: *service
    cpu_shares: 256   # as in compose.yaml
    command: ["a3cqp", "record", "${RECORDING:-runs/recording.mcap}"]
    environment:
      A3CQP_ROBOT: "${ROBOT:-panda}"
      A3CQP_MODE: client
      A3CQP_USER: a3cqp-recorder
      A3CQP_PASSWORD: "${A3CQP_PASSWORD_RECORDER}"
    depends_on: {router: {condition: service_healthy}}
    profiles: [record]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "recorder"]
      start_period: 30s

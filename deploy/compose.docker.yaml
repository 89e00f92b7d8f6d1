# Docker Compose only, over deploy/compose.yaml (`a3cqp up` never reads this file):
#   docker-compose -f deploy/compose.yaml -f deploy/compose.docker.yaml up --build
# Every container connects to the router by its service name and listens on all its addresses
# (port 0: any free one), so peers on the compose network reach each other directly.
# Docker Compose has no replicas-by-variable: `agents` is the x axis (${AXIS:-x}), the other five
# axes are services of their own here.

x-endpoints: &endpoints
  A3CQP_ROBOT: ${ROBOT:-panda}
  A3CQP_CONNECT: tcp/router:7447
  A3CQP_LISTEN: tcp/0.0.0.0:0

x-agent: &agent
  image: a3cqp:latest
  build: {context: .., dockerfile: deploy/Dockerfile}
  entrypoint: ["env"]
  restart: on-failure
  deploy:
    restart_policy: {condition: on-failure, delay: 1s, max_attempts: 5}
  environment: *endpoints
  depends_on: {controller: {condition: service_healthy}}

services:
  router:
    environment:
      A3CQP_ROBOT: ${ROBOT:-panda}
      A3CQP_LISTEN: tcp/0.0.0.0:7447
  sim: {environment: *endpoints}
  controller: {environment: *endpoints}
  agents: {environment: *endpoints}
  agents-y:
    <<: *agent
    command: ["a3cqp", "agent", "--axis", "y"]
    healthcheck: {test: ["CMD", "a3cqp", "alive", "agent-y"], start_period: 60s}
  agents-z:
    <<: *agent
    command: ["a3cqp", "agent", "--axis", "z"]
    healthcheck: {test: ["CMD", "a3cqp", "alive", "agent-z"], start_period: 60s}
  agents-rx:
    <<: *agent
    command: ["a3cqp", "agent", "--axis", "rx"]
    healthcheck: {test: ["CMD", "a3cqp", "alive", "agent-rx"], start_period: 60s}
  agents-ry:
    <<: *agent
    command: ["a3cqp", "agent", "--axis", "ry"]
    healthcheck: {test: ["CMD", "a3cqp", "alive", "agent-ry"], start_period: 60s}
  agents-rz:
    <<: *agent
    command: ["a3cqp", "agent", "--axis", "rz"]
    healthcheck: {test: ["CMD", "a3cqp", "alive", "agent-rz"], start_period: 60s}
  job:
    environment: *endpoints
    depends_on:
      agents-y: {condition: service_healthy}
      agents-z: {condition: service_healthy}
      agents-rx: {condition: service_healthy}
      agents-ry: {condition: service_healthy}
      agents-rz: {condition: service_healthy}
  operator: {environment: *endpoints}
  dashboard: {environment: *endpoints}
  recorder: {environment: *endpoints}

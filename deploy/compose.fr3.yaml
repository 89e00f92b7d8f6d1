# The a3cqp stack on a Franka FR3, docker-compose style like deploy/compose.yaml (read the header
# there: the launcher's model, liveliness, restarts, cpu_shares, host groups). `a3cqp up --robot
# franka-sim` and `a3cqp up --robot franka --robot-ip ADDR [--ft-sensor HOST]` read this file
# (docs/robot.md, docs/deployment.md); they set its variables and profiles:
#
#   --robot franka-sim  profile `franka-sim` (a3cqp franka-sim: the FR3's protocol on 127.0.0.1:1337),
#                       ROBOT_IP=127.0.0.1; no F/T sensor (force control off)
#   --robot franka      ROBOT_IP=ADDR (the arm's FCI address); with --ft-sensor HOST also profile `ft`
#                       (a3cqp ftsensor on state/ft), FT_SENSOR_HOST=HOST
#   --profile record    the recorder, as in deploy/compose.yaml
#
# No simulator (the controller publishes state/joints from the arm) and no operator service (on the
# arm the operator's hand is a real one). Never run `ftsensor` beside the PyBullet sim of
# deploy/compose.yaml: both publish state/ft.
#
# Docker Compose reads it too (docker-compose -p a3cqp -f deploy/compose.fr3.yaml --profile
# franka-sim config); the controller waits for franka-sim through x-a3cqp.after (a3cqp up only),
# since a depends_on on a service whose profile is off fails in Compose.

x-service: &service
  image: a3cqp:latest
  build: {context: .., dockerfile: deploy/Dockerfile}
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

  franka-sim:
    <<: *service
    x-a3cqp: {host: robot}
    # The FR3 simulated in MuJoCo behind libfranka's protocol (port 1337: one per machine).
    command: ["a3cqp", "franka-sim"]
    depends_on: {router: {condition: service_healthy}}
    profiles: [franka-sim]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "franka-sim"]
      start_period: 90s

  ftsensor:
    <<: *service
    x-a3cqp: {host: robot}
    # The ATI Net F/T on the real arm's flange (empty FT_SENSOR_HOST: ftsensor.sensor_host).
    command: ["a3cqp", "ftsensor", "--sensor-host", "${FT_SENSOR_HOST:-}"]
    depends_on: {router: {condition: service_healthy}}
    profiles: [ft]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "ftsensor"]
      start_period: 30s

  controller:
    <<: *service
    x-a3cqp:
      host: robot
      # when their profiles are on: franka-sim listening, the F/T sensor biased before the arm moves
      after: [franka-sim, ftsensor]
    command: ["a3cqp", "controller", "--robot", "franka", "--robot-ip", "${ROBOT_IP:-127.0.0.1}"]
    depends_on: {router: {condition: service_healthy}}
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

  dashboard:
    <<: *service
    cpu_shares: 256
    x-a3cqp: {host: edge}
    command: ["a3cqp", "dashboard", "--robot", "franka", "--port", "${DASHBOARD_PORT:-8080}"]
    depends_on: {router: {condition: service_healthy}}
    ports: ["8080:8080"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "dashboard"]
      start_period: 60s

  recorder:
    <<: *service
    cpu_shares: 256
    x-a3cqp: {host: edge}
    command: ["a3cqp", "record", "${RECORDING:-runs/recording.mcap}",
              "--keys", "a3cqp/${ROBOT:-panda}/${RECORD_KEYS:-**}"]
    depends_on: {router: {condition: service_healthy}}
    profiles: [record]
    volumes: ["../runs:/opt/a3cqp/runs"]
    healthcheck:
      test: ["CMD", "a3cqp", "alive", "recorder"]
      start_period: 30s

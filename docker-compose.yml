# A whole experiment in containers: a Zenoh router and the three services as its clients.
#   docker compose up --build --exit-code-from learner
# Environment (all optional; docs/OPERATIONS.md, "Docker compose"):
#   TRACKSHIFT_CONFIG  experiment file (TOML) on the host   [./trackshift/configs/default.toml]
#   TRACKSHIFT_RUN_ID  run id, also the run directory ./runs/<id>   [compose]
#   TRACKSHIFT_UID / TRACKSHIFT_GID  owner of the files written to ./runs   [1000 / 1000]
#   TORCH_INDEX_URL    build arg: pip index of torch's wheels   [unset: the Dockerfile's, CPU]
name: trackshift

x-trackshift-service: &trackshift-service
  # Built once, by the simulator service (below); the learner and the evaluator run the same
  # image. Compose does not try to pull it: another service of the file builds it.
  image: trackshift:local
  # An init process as PID 1 forwards SIGTERM to the service (docker compose down / abort).
  init: true
  # A crashed service resumes from its checkpoint in the run directory (docs/OPERATIONS.md,
  # "Resuming a run"); a clean exit (the run is done) is not restarted.
  restart: on-failure:5
  user: "${TRACKSHIFT_UID:-1000}:${TRACKSHIFT_GID:-1000}"
  volumes:
    - ./runs:/runs
    - ${TRACKSHIFT_CONFIG:-./trackshift/configs/default.toml}:/experiment.toml:ro
    # client mode, connect tcp/router:7447 (waits up to 60 s for it), multicast scouting off
    - ./trackshift/zenoh/compose-client.json5:/etc/trackshift/zenoh/client.json5:ro

# Healthy while the service's liveliness token is up on the router: `trackshift health ROLE`
# asks for trackshift/<run>/alive/<ROLE>. No --zenoh-config here: the services' file waits
# 60 s for the router, a healthcheck must answer within its timeout.
x-health: &health
  interval: 5s
  timeout: 20s
  retries: 3
  start_period: 120s
  start_interval: 2s

services:
  router:
    # The official router image, the same Zenoh release as the eclipse-zenoh 1.10.2 the
    # services use. Its entrypoint passes the arguments to zenohd.
    image: eclipse/zenoh:1.10.2
    init: true
    restart: "no"
    command: ["-c", "/etc/zenoh/router.json5", "--no-multicast-scouting"]
    volumes:
      - ./trackshift/zenoh/compose-router.json5:/etc/zenoh/router.json5:ro
    # No published port: only the services on this project's network reach the router.

  simulator:
    <<: *trackshift-service
    build:
      context: .
      args:
        # Passed only when set: unset, the Dockerfile's default (PyTorch's CPU wheels) holds.
        - TORCH_INDEX_URL
    depends_on:
      router:
        condition: service_started
    command:
      - trackshift
      - simulator
      - --config
      - /experiment.toml
      - --run-dir
      - /runs/${TRACKSHIFT_RUN_ID:-compose}
      - --run-id
      - ${TRACKSHIFT_RUN_ID:-compose}
      - --zenoh-config
      - /etc/trackshift/zenoh/client.json5
      - --mode
      - client
      - --connect
      - tcp/router:7447
    healthcheck:
      <<: *health
      test:
        - CMD
        - trackshift
        - health
        - simulator
        - --run-id
        - ${TRACKSHIFT_RUN_ID:-compose}
        - --mode
        - client
        - --connect
        - tcp/router:7447
        - --timeout
        - "10"

  # Started once the simulator is up: it waits for the learner and the evaluator before the
  # schedule starts, and the learner asks it for a replay when it resumes.
  learner:
    <<: *trackshift-service
    depends_on:
      router:
        condition: service_started
      simulator:
        condition: service_healthy
    command:
      - trackshift
      - learner
      - --config
      - /experiment.toml
      - --run-dir
      - /runs/${TRACKSHIFT_RUN_ID:-compose}
      - --run-id
      - ${TRACKSHIFT_RUN_ID:-compose}
      - --zenoh-config
      - /etc/trackshift/zenoh/client.json5
      - --mode
      - client
      - --connect
      - tcp/router:7447
    healthcheck:
      <<: *health
      test:
        - CMD
        - trackshift
        - health
        - learner
        - --run-id
        - ${TRACKSHIFT_RUN_ID:-compose}
        - --mode
        - client
        - --connect
        - tcp/router:7447
        - --timeout
        - "10"

  evaluator:
    <<: *trackshift-service
    depends_on:
      router:
        condition: service_started
      simulator:
        condition: service_healthy
      learner:
        condition: service_healthy
    command:
      - trackshift
      - evaluator
      - --config
      - /experiment.toml
      - --run-dir
      - /runs/${TRACKSHIFT_RUN_ID:-compose}
      - --run-id
      - ${TRACKSHIFT_RUN_ID:-compose}
      - --zenoh-config
      - /etc/trackshift/zenoh/client.json5
      - --mode
      - client
      - --connect
      - tcp/router:7447
    healthcheck:
      <<: *health
      test:
        - CMD
        - trackshift
        - health
        - evaluator
        - --run-id
        - ${TRACKSHIFT_RUN_ID:-compose}
        - --mode
        - client
        - --connect
        - tcp/router:7447
        - --timeout
        - "10"

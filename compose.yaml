# A distributed run: the world (Zenoh router, lock-step clock) and one agent container per aircraft,
# on an internal network. `docker compose up --build --abort-on-container-exit --exit-code-from world`
# returns the world's exit code (0: the run completed); the results are written to ./out/result.json.
#   DAA_SCENARIO=scenarios/circle6.toml docker compose --profile circle6 up --build ...   (6 aircraft)
name: daa

x-image: &image
  image: daa-mpc:dist
  build:
    context: .
    args:
      BASE: ${DAA_BASE:-python:3.11-slim}
  networks: [sim]

x-agent: &agent
  <<: *image
  depends_on: [world]
  stop_grace_period: 5s

services:
  world:
    <<: *image
    command: [daa-world, --listen, "tcp/0.0.0.0:7447", --run, compose, --join-timeout, "300",
              --scenario, "${DAA_SCENARIO:-scenarios/paper_90deg_120kt_partial.toml}", --out, /out/result.json]
    volumes: ["./out:/out"]
    stop_grace_period: 10s
  agent1:
    <<: *agent
    command: [daa-agent, --id, "1", --connect, "tcp/world:7447", --run, compose]
  agent2:
    <<: *agent
    command: [daa-agent, --id, "2", --connect, "tcp/world:7447", --run, compose]
  agent3:
    <<: *agent
    profiles: [circle6]
    command: [daa-agent, --id, "3", --connect, "tcp/world:7447", --run, compose]
  agent4:
    <<: *agent
    profiles: [circle6]
    command: [daa-agent, --id, "4", --connect, "tcp/world:7447", --run, compose]
  agent5:
    <<: *agent
    profiles: [circle6]
    command: [daa-agent, --id, "5", --connect, "tcp/world:7447", --run, compose]
  agent6:
    <<: *agent
    profiles: [circle6]
    command: [daa-agent, --id, "6", --connect, "tcp/world:7447", --run, compose]

networks:
  sim:
    internal: true

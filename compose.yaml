# A distributed run: the world (Zenoh router, lock-step clock, scoring) and agent containers that
# take their aircraft at join (`daa-agent --id auto`), on an internal network.
#   docker compose up --build                          # the paper's 90 deg / 120 kt partial encounter, 2 agents
#   DAA_SCENARIO=circle6.toml DAA_AGENTS=6 docker compose up --build
#   docker compose up --build -d && docker compose wait world   # the world's exit code (0 completed, 4 degraded)
# DAA_SCENARIO names a file in DAA_SCENARIOS (default ./scenarios, mounted read-only); DAA_AGENTS is
# how many agent containers to start (one per aircraft; a surplus one exits 3 "no aircraft left").
# The ACAS Xu networks are mounted read-only from DAA_ACASXU_DIR (default ../shared/acasxu).
# DAA_LEASE_MS: the Zenoh link lease of the world and the agents (default 3000, DEFAULT_LEASE_MS); with
# many more agent containers than cores give them longer (20000 for 52 on 2 cores), or a container
# left unscheduled that long is dropped and rejoins. Random traffic (`daa traffic --emit FILE`):
#   DAA_SCENARIO=traffic.toml DAA_AGENTS=52 DAA_LEASE_MS=20000 docker compose up --build
# The world alone decides when the run ends: an agent container that stops (or is killed) leaves
# its aircraft on its last plan, the world finishes and scores the run (`degraded`), and the other
# agents exit when it says stop. Results: ${DAA_OUT:-./out}/result.json.
# A SITL aircraft (JSBSim behind ArduPlane's GUIDED MAVLink subset) in its own container, flown by
# its agent over MAVLink: --profile sitl, with a scenario that has one aircraft on dynamics = "sitl"
# (DAA_SITL_ID, default 2), and DAA_AGENTS for the others:
#   DAA_SCENARIO=paper_90deg_120kt_partial_sitl.toml DAA_AGENTS=1 docker compose --profile sitl up --build
# Agents on other hosts: compose.remote.yaml (mTLS, a published port).
name: daa

x-image: &image
  image: daa-mpc:dist
  build:
    context: .
    args:
      BASE: ${DAA_BASE:-python:3.11-slim}
  environment:
    DAA_ACASXU_DIR: /acasxu
  networks: [sim]

services:
  world:
    <<: *image
    # --trusted-network: the sim network is internal (no route out, no published port), so only this
    # run's containers reach the world's port; a run across hosts uses --secure instead (docs/security.md)
    command: [daa-world, --listen, "tcp/0.0.0.0:7447", --trusted-network, --run, compose, --join-timeout, "300", --progress, "10",
              --lease-ms, "${DAA_LEASE_MS:-3000}",
              --sitl, process, --scenario, "/scenarios/${DAA_SCENARIO:-paper_90deg_120kt_partial.toml}",
              --out, /out/result.json]
    volumes:
      - "${DAA_SCENARIOS:-./scenarios}:/scenarios:ro"
      - "${DAA_ACASXU_DIR:-../shared/acasxu}:/acasxu:ro"
      - "${DAA_OUT:-./out}:/out"
    stop_grace_period: 10s
  agent:
    <<: *image
    command: [daa-agent, --id, auto, --connect, "tcp/world:7447", --run, compose, --lease-ms, "${DAA_LEASE_MS:-3000}"]
    volumes:
      - "${DAA_ACASXU_DIR:-../shared/acasxu}:/acasxu:ro"
    deploy:
      replicas: ${DAA_AGENTS:-2}
    depends_on: [world]
    stop_grace_period: 5s
  sitl:  # the truth of aircraft DAA_SITL_ID, stepped by the world (daa-world --sitl process)
    <<: *image
    profiles: [sitl]
    command: [daa-sitl, --id, "${DAA_SITL_ID:-2}", --world, "tcp/world:7447", --run, compose,
              --mavlink, "udpin:0.0.0.0:14550"]
    depends_on: [world]
    stop_grace_period: 5s
  sitl-agent:  # its agent, flying it over MAVLink in GUIDED
    <<: *image
    profiles: [sitl]
    command: [daa-agent, --id, "${DAA_SITL_ID:-2}", --connect, "tcp/world:7447", --run, compose,
              --autopilot, "udpout:sitl:14550"]
    volumes:
      - "${DAA_ACASXU_DIR:-../shared/acasxu}:/acasxu:ro"
    depends_on: [sitl]
    stop_grace_period: 5s

networks:
  sim:
    internal: true

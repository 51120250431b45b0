# Agents on other hosts: the world listens with mTLS on a published port and admits each aircraft
# only with its own certificate (Zenoh access control; README "Security").
#   daa keys keys --scenario scenarios/X.toml --host WORLD_HOST_NAME_OR_IP
#   DAA_SCENARIO=X.toml docker compose -f compose.yaml -f compose.remote.yaml up --build
# Give the host of aircraft N only keys/ca.pem and keys/aircraft-N.pem, .key; there:
#   daa-agent --id auto --secure DIR --connect tls/WORLD_HOST_NAME_OR_IP:7447
# (--id auto takes the aircraft of the one certificate in DIR). No agent container is started here
# unless DAA_AGENTS says so, and those would need a folder each: local agents join like remote ones.
services:
  world:
    command: [daa-world, --listen, "tls/0.0.0.0:7447", --secure, /keys, --run, compose, --join-timeout, "300",
              --progress, "10", --scenario, "/scenarios/${DAA_SCENARIO:-paper_90deg_120kt_partial.toml}",
              --out, /out/result.json]
    volumes:
      - "${DAA_SCENARIOS:-./scenarios}:/scenarios:ro"
      - "${DAA_ACASXU_DIR:-../shared/acasxu}:/acasxu:ro"
      - "${DAA_OUT:-./out}:/out"
      - "${DAA_KEYS:-./keys}:/keys:ro"
    ports: ["${DAA_PORT:-7447}:7447"]
    networks: [sim, public]
  agent:
    deploy:
      replicas: ${DAA_AGENTS:-0}

networks:
  public: {}

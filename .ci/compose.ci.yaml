# CI override of compose.yaml (.ci/compose_test.sh): the debootstrapped base image, the wheels
# downloaded on the host (docker/wheels/, installed offline), and a short encounter.
x-ci-build: &ci-build
  build:
    args:
      BASE: daa-base:bookworm
      PIP_INSTALL_ARGS: "--no-index --find-links /wheels"

services:
  world:
    <<: *ci-build
    command: [daa-world, --listen, "tcp/0.0.0.0:7447", --run, compose, --join-timeout, "300",
              --track, "90", --speed, "120", --equipage, partial, --t-cpa, "150", --duration, "200",
              --out, /out/result.json]
  agent1:
    <<: *ci-build
  agent2:
    <<: *ci-build

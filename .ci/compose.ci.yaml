# CI override of compose.yaml (.ci/compose_test.sh): the debootstrapped base image and the wheels
# downloaded on the host (docker/wheels/, installed offline). The scenarios come from DAA_SCENARIOS.
x-ci-build: &ci-build
  build:
    args:
      BASE: daa-base:bookworm
      PIP_INSTALL_ARGS: "--no-index --find-links /wheels"

services:
  world:
    <<: *ci-build
  agent:
    <<: *ci-build
  sitl:
    <<: *ci-build
  sitl-agent:
    <<: *ci-build

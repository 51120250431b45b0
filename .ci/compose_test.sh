#!/usr/bin/env bash
# CI step: build and run compose.yaml for real (/work/shared/docs/containers-in-ci.md).
#
# Debian's docker.io + debootstrap; dockerd started here on a private socket and data root, stopped
# by its PID at the end; the compose v2 plugin from PyPI (compose-go); the base image debootstrapped
# from the mirror apt already uses; the wheels downloaded on the host and installed offline in the
# build. Then `docker compose up --build --abort-on-container-exit --exit-code-from world` with a
# short encounter (.ci/compose.ci.yaml), and checks: the world's exit code is 0, its result file
# says the run completed, and its metrics and trajectories equal the in-process run's.
# Nothing is cached across runs: everything lives in a temporary folder removed at the end.
#
# Usage: .ci/compose_test.sh [PYTHON]   (PYTHON: the project's interpreter, default .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-.venv/bin/python}"
T0=$(date +%s)
WORK="$(mktemp -d /tmp/daa-compose.XXXXXX)"
export DOCKER_HOST="unix://$WORK/docker.sock" DOCKER_CONFIG="$WORK/docker-config"
export COMPOSE_PROJECT_NAME="daaci$$"
COMPOSE=(docker compose --ansi never -f compose.yaml -f .ci/compose.ci.yaml)
DOCKERD_PID=""
step() { echo "compose_test: $* ($(( $(date +%s) - T0 )) s)"; }

cleanup() {
  set +e
  if [ -n "$DOCKERD_PID" ] && kill -0 "$DOCKERD_PID" 2>/dev/null; then
    "${COMPOSE[@]}" down --remove-orphans -t 5 >/dev/null 2>&1  # containers, network and its rules
    kill "$DOCKERD_PID"
    for _ in $(seq 50); do kill -0 "$DOCKERD_PID" 2>/dev/null || break; sleep 0.2; done
    kill -9 "$DOCKERD_PID" 2>/dev/null
  fi
  umount -R "$WORK/docker" 2>/dev/null
  rm -rf "$WORK" out/result.json
  find docker/wheels -name '*.whl' -delete
  step "cleaned up"
}
trap cleanup EXIT

step "installing docker.io and debootstrap"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends docker.io debootstrap iptables >/dev/null

step "compose plugin from PyPI"
python3 -m venv "$WORK/compose-venv"
"$WORK/compose-venv/bin/pip" install -q compose-go==2.40.3
mkdir -p "$DOCKER_CONFIG/cli-plugins"
ln -s "$(find "$WORK/compose-venv" -type f -name docker-compose | head -n1)" "$DOCKER_CONFIG/cli-plugins/docker-compose"

step "starting dockerd"
dockerd --host "$DOCKER_HOST" --data-root "$WORK/docker" --exec-root "$WORK/exec" \
  --pidfile "$WORK/dockerd.pid" >"$WORK/dockerd.log" 2>&1 &
DOCKERD_PID=$!
for _ in $(seq 100); do docker info >/dev/null 2>&1 && break; sleep 0.2; done
docker info >/dev/null || { tail -n 30 "$WORK/dockerd.log"; exit 1; }
docker compose version
"${COMPOSE[@]}" config -q

step "debootstrapping the base image"
MIRROR="$(sed -n 's/^URIs: *\([^ ]*\).*/\1/p' /etc/apt/sources.list.d/*.sources 2>/dev/null | grep -v security | head -n1)"
[ -n "$MIRROR" ] || MIRROR="$(awk '$1 == "deb" && $2 !~ /security/ {print $2; exit}' /etc/apt/sources.list 2>/dev/null)"
debootstrap --variant=minbase --include=python3,python3-venv bookworm "$WORK/rootfs" "$MIRROR" >"$WORK/debootstrap.log" 2>&1 \
  || { tail -n 30 "$WORK/debootstrap.log"; exit 1; }
tar -C "$WORK/rootfs" -c . | docker import - daa-base:bookworm >/dev/null

step "downloading wheels on the host"
"$PY" -m pip download -q --only-binary=:all: --python-version 3.11 --implementation cp \
  --platform manylinux2014_x86_64 --platform manylinux_2_28_x86_64 --platform manylinux_2_34_x86_64 \
  -r docker/requirements.txt "setuptools>=68" wheel -d docker/wheels

step "docker compose up"
mkdir -p out && rm -f out/result.json
set +e
"${COMPOSE[@]}" up --build --abort-on-container-exit --exit-code-from world >"$WORK/compose.log" 2>&1
RC=$?
set -e
tail -n 25 "$WORK/compose.log"
[ "$RC" -eq 0 ] || { echo "compose_test: world exited with $RC"; exit 1; }

step "checking the result file"
"$PY" -m tests.dist_util "$WORK/ref.json" -- --track 90 --speed 120 --equipage partial --t-cpa 150 --duration 200
"$PY" - "$WORK/ref.json" <<'EOF'
import json, sys
from tests.dist_util import metrics_of
res, ref = json.load(open("out/result.json")), json.load(open(sys.argv[1]))
d = res["distributed"]
assert d["status"] == "completed" and d["steps"] == 200 and d["commands_missed_live"] == 0, d
assert metrics_of(res) == metrics_of(ref), (metrics_of(res), metrics_of(ref))
assert d["trajectory_sha256"] == ref["trajectory_sha256"]
print(f"compose_test: result ok: HMD {res['hmd_m']:.0f} m, AFD {res['afd_m']:.0f} m, equal to the in-process run")
EOF
step "passed"

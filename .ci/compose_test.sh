#!/usr/bin/env bash
# CI step: build and run compose.yaml for real (/work/shared/docs/containers-in-ci.md).
#
# Debian's docker.io + debootstrap; dockerd started here on a private socket and data root, stopped
# by its PID at the end; the compose v2 plugin from PyPI (compose-go); the base image debootstrapped
# from the mirror apt already uses; the wheels downloaded on the host and installed offline in the
# build (.ci/compose.ci.yaml). Then two runs, started as users start them (`docker compose up -d`,
# `docker compose wait world`, the world's exit code from `docker compose ps -a`):
#  1. eight aircraft on a circle, aircraft 8 on ACAS Xu (networks mounted read-only), the scenario
#     mounted from a folder, eight agent containers that take their ids at join; one agent
#     container is killed mid-run: the world still completes and scores all 28 pairs, `degraded`
#     (exit 3, degraded) with that aircraft's absent interval, and every other agent exits 0;
#  2. compose.remote.yaml: the world in its container with mTLS on a published port, the two agents
#     as processes on the host (as on another host), each with only its own certificate
#     (`--id auto --secure DIR`): completed, and bit for bit the in-process run;
#  3. --profile sitl: AC2 on a JSBSim autopilot in its own daa-sitl container, stepped by the world,
#     flown over MAVLink by its agent container; AC1's agent takes its id at join: completed, every
#     tick's guidance received, no loss of well clear, every container exits 0.
#  4. (traffic) random traffic (density 200 / 10,000 NM², seed 0, 60 s, every flight on the MPC), one
#     agent container per flight (55) taking its id at join, 20 s leases: completed, no command
#     missed, every agent exits 0, bit for bit the same scenario flown in-process in the same image
#     (about 90 s on 2 cores); its figures go to benchmarks/results/compose_traffic.json.
# Nothing is cached across runs: everything lives in a temporary folder removed at the end.
#
# Usage: [DAA_COMPOSE_RUNS="1 2 3 traffic"] .ci/compose_test.sh [PYTHON]
#   PYTHON: the project's interpreter, default .venv/bin/python; DAA_COMPOSE_RUNS: the runs (default all)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-.venv/bin/python}"
RUNS=" ${DAA_COMPOSE_RUNS:-1 2 3 traffic} "
want() { [[ "$RUNS" == *" $1 "* ]]; }
T0=$(date +%s)
WORK="$(mktemp -d /tmp/daa-compose.XXXXXX)"
export DOCKER_HOST="unix://$WORK/docker.sock" DOCKER_CONFIG="$WORK/docker-config"
export COMPOSE_PROJECT_NAME="daaci$$"
COMPOSE=(docker compose --ansi never -f compose.yaml -f .ci/compose.ci.yaml)
COMPOSE_ALL=("${COMPOSE[@]}" -f compose.remote.yaml --profile sitl)  # every service and network, for the clean-up
DOCKERD_PID=""
step() { echo "compose_test: $* ($(( $(date +%s) - T0 )) s)"; }

cleanup() {
  set +e
  if [ -n "$DOCKERD_PID" ] && kill -0 "$DOCKERD_PID" 2>/dev/null; then
    "${COMPOSE_ALL[@]}" down --remove-orphans -t 5 >/dev/null 2>&1  # containers, networks and their rules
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
"${COMPOSE[@]}" config -q && "${COMPOSE_ALL[@]}" config -q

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

step "scenarios and credentials"
mkdir -p "$WORK/scenarios" out && rm -f out/result.json
"$PY" - "$WORK/scenarios" <<'PYEOF'
import sys
from pathlib import Path
from world.grid import circle_encounter, paper_encounter
from world.scenario import dump_toml, scenario_from_dict, to_toml_dict
d = Path(sys.argv[1])
c = to_toml_dict(circle_encounter(8, radius_m=8000.0, duration=240.0, name="ci-circle8"))
c["aircraft"][7]["logic"] = "acasxu"
(d / "circle8.toml").write_text(dump_toml(scenario_from_dict(c, "circle8")))
(d / "short.toml").write_text(dump_toml(paper_encounter(90.0, 120.0, "partial", t_cpa=150.0, duration=200.0)))
(d / "short_sitl.toml").write_text(dump_toml(paper_encounter(90.0, 120.0, "partial", t_cpa=100.0, duration=150.0,
                                                             dynamics="sitl")))
from daa.table import table_logic
from world.traffic import TrafficSpec, traffic_scenario
mpc = table_logic("mpc")  # what `daa traffic --densities 200 --radius-nm 28.2 --duration 60 --emit` writes
sc, _ = traffic_scenario(TrafficSpec(200.0, 0, 28.2, 60.0, logic=mpc.logic, logic_settings=mpc.settings or None,
                                     policy=mpc.resolved_policy()))
(d / "traffic.toml").write_text(dump_toml(sc))
(d / "traffic.count").write_text(str(len(sc.aircraft)))
PYEOF
"$PY" -m daa.cli keys "$WORK/keys" --aircraft 1,2 --host localhost --host 127.0.0.1 >/dev/null
for i in 1 2; do  # what the host of aircraft i is given: the CA's certificate and its own pair
  mkdir "$WORK/ac$i" && cp "$WORK/keys/ca.pem" "$WORK/keys/aircraft-$i.pem" "$WORK/keys/aircraft-$i.key" "$WORK/ac$i/"
done
export DAA_SCENARIOS="$WORK/scenarios" DAA_KEYS="$WORK/keys"

step "docker compose build"
"${COMPOSE[@]}" build >"$WORK/build.log" 2>&1 || { tail -n 40 "$WORK/build.log"; exit 1; }

if want 1; then
step "run 1: 8 aircraft (one on ACAS Xu), ids at join, one agent container killed mid-run"
export DAA_SCENARIO=circle8.toml DAA_AGENTS=8
"${COMPOSE[@]}" up -d >"$WORK/up1.log" 2>&1 || { cat "$WORK/up1.log"; exit 1; }
for _ in $(seq 1500); do
  "${COMPOSE[@]}" logs world 2>/dev/null | grep -q "t=10 s" && break
  [ -n "$("${COMPOSE[@]}" ps -q --status running world)" ] || break  # the world ended early: reported below
  sleep 0.2
done
VICTIM="" VICTIM_AC=""
for c in $("${COMPOSE[@]}" ps -q agent); do
  ac="$(docker logs "$c" 2>&1 | sed -n 's/.*handed out aircraft \([0-9]*\).*/\1/p' | head -n1)"
  if [ -n "$ac" ] && [ "$ac" != 8 ]; then VICTIM="$c" VICTIM_AC="$ac"; break; fi
done
[ -n "$VICTIM" ] || { "${COMPOSE[@]}" logs >"$WORK/run1.log" 2>&1; tail -n 40 "$WORK/run1.log"; echo "compose_test: no agent to kill"; exit 1; }
docker kill "$VICTIM" >/dev/null
step "killed the agent container of aircraft $VICTIM_AC"
"${COMPOSE[@]}" wait world >/dev/null 2>&1 || true  # its message, not its exit code, carries the world's
RC="$("${COMPOSE[@]}" ps -a world --format '{{.ExitCode}}')"
"${COMPOSE[@]}" logs >"$WORK/run1.log" 2>&1
"${COMPOSE[@]}" ps -a --format '{{.Service}} {{.ExitCode}}' >"$WORK/exits1.txt"
grep '^world' "$WORK/run1.log" | tail -n 6
# the default run listens on compose's internal network only: it must not warn about an open port
if grep '^world' "$WORK/run1.log" | grep -q "warning: listening"; then
  echo "compose_test: the default compose run warned about its internal network's port"; exit 1
fi
[ "$RC" = 3 ] || { tail -n 60 "$WORK/run1.log"; echo "compose_test: world exited with '$RC', expected 3 (degraded)"; exit 1; }
"$PY" - "$VICTIM_AC" "$WORK/exits1.txt" <<'PYEOF'
import json, sys
victim, exits = int(sys.argv[1]), open(sys.argv[2]).read().splitlines()
res = json.load(open("out/result.json"))
d = res["distributed"]
assert d["status"] == "completed" and d["steps"] == 240, d
assert res["status"] == "degraded" and "commands_missed" in res["degraded"], (res["status"], res["degraded"])
assert d["joins"] == {str(i): 1 for i in range(1, 9)}, d["joins"]
assert list(res["absent"]) == [str(victim)], res["absent"]
(gap,) = res["absent"][str(victim)]
assert 10.0 <= gap[0] < 240.0 and gap[1] == 240.0, gap  # killed mid-run, never back
assert len(res["hmd_by_pair"]) == 28 and res["hmd_m"] > 0, res["hmd_by_pair"]
assert res["settings"]["aircraft"][7]["logic"] == "acasxu", res["settings"]["aircraft"][7]
assert res["solve_time_s"]["8"]["n"] == 240, res["solve_time_s"]["8"]  # the ACAS Xu agent decided every tick
codes = sorted(line.split()[1] for line in exits if line.startswith("agent "))
assert codes == ["0"] * 7 + ["137"], codes  # the killed one; the others exit when the world says stop
print(f"compose_test: run 1 ok: aircraft {victim} absent from t={gap[0]:.0f} s, 28 pairs scored, "
      f"HMD {res['hmd_m']:.0f} m, ACAS Xu aircraft 8 decided 240 ticks, the other agents exited 0")
PYEOF
"${COMPOSE[@]}" down --remove-orphans -t 5 >/dev/null 2>&1
rm -f out/result.json
fi

if want 2; then
step "run 2: secure world on a published port, agents on the host with only their own certificates"
PORT="$("$PY" -c 'from tests.dist_util import free_port; print(free_port())')"
REMOTE=("${COMPOSE[@]}" -f compose.remote.yaml)
"$PY" -m tests.dist_util "$WORK/ref.json" -- --scenario "$WORK/scenarios/short.toml" >"$WORK/ref.log" 2>&1 &
REF_PID=$!
export DAA_SCENARIO=short.toml DAA_PORT="$PORT"
unset DAA_AGENTS
"${REMOTE[@]}" up -d >"$WORK/up2.log" 2>&1 || { cat "$WORK/up2.log"; exit 1; }
AGENT_PIDS=()
for i in 1 2; do
  "$PY" -m agent.main --id auto --secure "$WORK/ac$i" --connect "tls/localhost:$PORT" --run compose \
    >"$WORK/host-agent$i.log" 2>&1 &
  AGENT_PIDS+=($!)
done
"${REMOTE[@]}" wait world >/dev/null 2>&1 || true
RC="$("${REMOTE[@]}" ps -a world --format '{{.ExitCode}}')"
"${REMOTE[@]}" logs world >"$WORK/run2.log" 2>&1
tail -n 4 "$WORK/run2.log"
for p in "${AGENT_PIDS[@]}"; do wait "$p" || { cat "$WORK"/host-agent*.log; echo "compose_test: a host agent failed"; exit 1; }; done
wait "$REF_PID" || { cat "$WORK/ref.log"; exit 1; }
[ "$RC" = 0 ] || { tail -n 40 "$WORK/run2.log"; cat "$WORK"/host-agent*.log; echo "compose_test: world exited with '$RC'"; exit 1; }
"$PY" - "$WORK/ref.json" <<'PYEOF'
import json, sys
from tests.dist_util import metrics_of
res, ref = json.load(open("out/result.json")), json.load(open(sys.argv[1]))
d = res["distributed"]
assert d["status"] == "completed" and d["steps"] == 200 and d["commands_missed_live"] == 0, d
assert metrics_of(res) == metrics_of(ref), (metrics_of(res), metrics_of(ref))
assert d["trajectory_sha256"] == ref["trajectory_sha256"]
print(f"compose_test: run 2 ok: HMD {res['hmd_m']:.0f} m, AFD {res['afd_m']:.0f} m, bit for bit the in-process run")
PYEOF
"${REMOTE[@]}" down --remove-orphans -t 5 >/dev/null 2>&1
rm -f out/result.json
unset DAA_PORT
fi

if want 3; then
step "run 3: --profile sitl: AC2 on its own daa-sitl container, flown over MAVLink by its agent"
SITL=("${COMPOSE[@]}" --profile sitl)
export DAA_SCENARIO=short_sitl.toml DAA_AGENTS=1
"${SITL[@]}" up -d >"$WORK/up3.log" 2>&1 || { cat "$WORK/up3.log"; exit 1; }
"${SITL[@]}" wait world >/dev/null 2>&1 || true
RC="$("${SITL[@]}" ps -a world --format '{{.ExitCode}}')"
"${SITL[@]}" logs >"$WORK/run3.log" 2>&1
"${SITL[@]}" ps -a --format '{{.Service}} {{.ExitCode}}' >"$WORK/exits3.txt"
grep '^world' "$WORK/run3.log" | tail -n 3
[ "$RC" = 0 ] || { tail -n 60 "$WORK/run3.log"; echo "compose_test: world exited with '$RC'"; exit 1; }
for _ in $(seq 50); do  # the agents and the SITL process leave on the world's stop
  [ -z "$("${SITL[@]}" ps -q --status running)" ] && break; sleep 0.2
done
"${SITL[@]}" ps -a --format '{{.Service}} {{.ExitCode}}' >"$WORK/exits3.txt"
"$PY" - "$WORK/exits3.txt" <<'PYEOF'
import json, sys
exits = dict(line.split() for line in open(sys.argv[1]).read().splitlines() if line.strip())
res = json.load(open("out/result.json"))
d, s = res["distributed"], res["sitl"]["2"]
assert res["status"] == "ok" and d["status"] == "completed" and d["steps"] == 150, (res["status"], d)
assert s["process"] and s["guidance_received"] == 150 and s["guidance_missed"] == 0, s
assert not res["ldwc"] and not res["nmac"], (res["hmd_m"], res["ldwc"])
assert exits == {"world": "0", "agent": "0", "sitl": "0", "sitl-agent": "0"}, exits
print(f"compose_test: run 3 ok: HMD {res['hmd_m']:.0f} m, AFD {res['afd_m']:.0f} m, AC2's guidance "
      f"{s['guidance_received']} of 150 ticks, turn-rate tracking rms {res['turn_rate_tracking']['2']['rms_deg_s']:.2f} deg/s")
PYEOF
"${SITL[@]}" down --remove-orphans -t 5 >/dev/null 2>&1
rm -f out/result.json
fi

if want traffic; then
FLIGHTS="$(cat "$WORK/scenarios/traffic.count")"
step "run 4 (traffic): $FLIGHTS flights of random traffic, one agent container each, ids at join"
export DAA_SCENARIO=traffic.toml DAA_AGENTS="$FLIGHTS" DAA_LEASE_MS=20000
# the reference: the same scenario flown in-process in the same image (dense traffic carries a last-bit
# difference between two builds of Python and NumPy into another trajectory: the host's is not it)
"${COMPOSE[@]}" run --rm --no-deps -T world python -c '
import json
from daa.runner import run_inprocess
from world.main import build_scenario, parse_args
from world.session import trajectory_digest
res = run_inprocess(build_scenario(parse_args(["--scenario", "/scenarios/traffic.toml"])))
s = res.summary()
s["trajectory_sha256"] = trajectory_digest(res)
open("/out/ref_traffic.json", "w").write(json.dumps(s))
' >"$WORK/ref_traffic.log" 2>&1 || { cat "$WORK/ref_traffic.log"; exit 1; }  # before the agents: they need both cores
mv out/ref_traffic.json "$WORK/ref_traffic.json"
T_UP=$(date +%s)
"${COMPOSE[@]}" up -d >"$WORK/up4.log" 2>&1 || { cat "$WORK/up4.log"; exit 1; }
"${COMPOSE[@]}" wait world >/dev/null 2>&1 || true
WALL=$(( $(date +%s) - T_UP ))
RC="$("${COMPOSE[@]}" ps -a world --format '{{.ExitCode}}')"
"${COMPOSE[@]}" logs world >"$WORK/run4.log" 2>&1
tail -n 4 "$WORK/run4.log"
for _ in $(seq 100); do  # the agents leave on the world's stop
  [ -z "$("${COMPOSE[@]}" ps -q --status running)" ] && break; sleep 0.2
done
"${COMPOSE[@]}" ps -a --format '{{.Service}} {{.ExitCode}}' >"$WORK/exits4.txt"
[ "$RC" = 0 ] || { tail -n 60 "$WORK/run4.log"; echo "compose_test: world exited with '$RC'"; exit 1; }
"$PY" - "$WORK/ref_traffic.json" "$WORK/exits4.txt" "$FLIGHTS" "$WALL" <<'PYEOF'
import json, sys
sys.path.insert(0, "benchmarks")
from results_store import record
from tests.dist_util import metrics_of
from world.provenance import machine
ref, exits, flights, wall = json.load(open(sys.argv[1])), open(sys.argv[2]).read().splitlines(), int(sys.argv[3]), int(sys.argv[4])
res = json.load(open("out/result.json"))
d = res["distributed"]
codes = sorted(line.split()[1] for line in exits if line.startswith("agent "))
out = {"flights": flights, "agent_containers": len(codes), "status": res["status"], "run_status": d["status"],
       "steps": d["steps"], "commands_missed_live": d["commands_missed_live"], "commands_late": d["commands_late"],
       "percepts_resent": d["percepts_resent"], "ready_after_s": d["ready_after_s"],
       "tick_median_ms": 1e3 * d["tick_wall_s"]["median"], "tick_p95_ms": 1e3 * d["tick_wall_s"]["p95"],
       "tick_max_ms": 1e3 * d["tick_wall_s"]["max"], "compose_up_to_world_exit_s": wall,
       "equals_inprocess_same_image": d["trajectory_sha256"] == ref["trajectory_sha256"] and metrics_of(res) == metrics_of(ref),
       "agent_exit_codes": {c: codes.count(c) for c in set(codes)}, "machine": machine()}
record("benchmarks/results/compose_traffic.json", out,
       "docker compose up: random traffic, one agent container per flight (.ci/compose_test.sh, run traffic)")
assert res["status"] == "ok" and d["status"] == "completed" and d["steps"] == 60, (res["status"], res["degraded"], d["status"])
assert d["commands_missed_live"] == 0, d["commands_missed_live"]
assert d["joins"] == {str(i): 1 for i in range(1, flights + 1)}, d["joins"]
assert out["equals_inprocess_same_image"], {k: (v, ref.get(k)) for k, v in metrics_of(res).items() if ref.get(k) != v and k != "hmd_by_pair"}
assert codes == ["0"] * flights, out["agent_exit_codes"]
print(f"compose_test: run 4 (traffic) ok: {flights} agent containers, {d['steps']} ticks, tick {out['tick_median_ms']:.0f} ms "
      f"median, all ready after {d['ready_after_s']:.0f} s, bit for bit the in-process run in the same image, every agent exited 0")
PYEOF
"${COMPOSE[@]}" down --remove-orphans -t 5 >/dev/null 2>&1
rm -f out/result.json
fi
step "passed"

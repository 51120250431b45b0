"""Scenario files: good ones load, bad ones are refused naming the field, with exit code 2."""
from pathlib import Path

import pytest
from typer.testing import CliRunner

from daa.cli import app
from world.grid import paper_encounter
from world.scenario import ScenarioError, load_scenario

SCEN = Path(__file__).resolve().parents[1] / "scenarios"
GOOD = (SCEN / "paper_90deg_120kt_partial.toml").read_text()


def test_shipped_scenario_matches_the_grid():
    sc = load_scenario(SCEN / "paper_90deg_120kt_partial.toml")
    ref = paper_encounter(90, 120, "partial")
    for a, b in zip(sc.aircraft, ref.aircraft):
        assert (a.x_m, a.y_m, a.speed, a.sigma) == pytest.approx((b.x_m, b.y_m, b.speed, b.sigma), abs=1e-6)
    assert sc.aircraft[0].speed == pytest.approx(61.7333, abs=1e-3)  # 120 kt in m/s


@pytest.mark.parametrize("edit,field", [
    (lambda s: s.replace("seed = 0", "seed = 0\ncolour = 3"), "colour"),
    (lambda s: s.replace("speed_kt = 120.0", "speed_kt = -120.0", 1), "aircraft.0 (id 1).speed_kt"),
    (lambda s: s.replace("x_m = 0.0", "x_m = nan", 1), "aircraft.0.x_m"),
    (lambda s: s.replace("y_m = -18520.0", "y_m = inf", 1), "aircraft.0.y_m"),
    (lambda s: s.replace("""route = [
    { x_m = 18520.0, y_m = 0.0, track_deg = 90.0 },
]""", "route = []"), "aircraft.1 (id 2).route"),
    (lambda s: s.replace("delay = \"auto\"", "delay = \"sometimes\""), "delay"),
    (lambda s: s.replace("track_deg = 90.0\nspeed_kt", "speed_kt"), "aircraft.1 (id 2).track_deg"),
])
def test_bad_file_names_the_field(tmp_path, edit, field):
    bad = edit(GOOD)
    assert bad != GOOD
    p = tmp_path / "bad.toml"
    p.write_text(bad)
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    assert field in str(err.value) and "bad.toml" in str(err.value)
    res = CliRunner().invoke(app, ["run", "--scenario", str(p)])
    assert res.exit_code == 2
    assert field in res.output


def test_missing_file_and_broken_toml(tmp_path):
    res = CliRunner().invoke(app, ["run", "--scenario", str(tmp_path / "nope.toml")])
    assert res.exit_code == 2 and "nope.toml" in res.output
    p = tmp_path / "broken.toml"
    p.write_text("name = [unclosed")
    res = CliRunner().invoke(app, ["run", "--scenario", str(p)])
    assert res.exit_code == 2 and "not valid TOML" in res.output


def test_bad_cli_values_exit_2():
    assert CliRunner().invoke(app, ["run", "--logic", "magic"]).exit_code == 2
    assert CliRunner().invoke(app, ["run", "--delay", "-3"]).exit_code == 2
    assert CliRunner().invoke(app, ["table", "--rows", "some"]).exit_code == 2


def test_acasxu_dir_option_names_a_missing_folder(tmp_path):
    res = CliRunner().invoke(app, ["run", "--logic", "acasxu", "--acasxu-dir", str(tmp_path / "nets")])
    assert res.exit_code == 2 and "nets" in res.output


def test_a_delay_longer_than_the_run_is_refused_at_once():
    import time

    for args in (["run", "--delay", "1e9"], ["run", "--delay", "100000"]):
        t0 = time.perf_counter()
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 2 and "longer than the run" in res.output, res.output
        assert time.perf_counter() - t0 < 5.0  # refused before any delay line is built


def test_a_delay_longer_than_the_run_in_a_file_names_the_aircraft(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text('name = "d"\nduration_s = 60\n[[aircraft]]\nid = 7\nx_m = 0\ny_m = 0\ntrack_deg = 0\n'
                 'speed_kt = 100\ndelay = 1e9\nroute = [ { x_m = 0, y_m = 1000, track_deg = 0 } ]\n')
    res = CliRunner().invoke(app, ["run", "--scenario", str(p)])
    assert res.exit_code == 2 and "aircraft id 7: delay" in res.output


def test_non_finite_grid_options_are_refused_with_their_name():
    for opt in ("--track", "--speed"):
        for v in ("nan", "inf", "-inf"):
            res = CliRunner().invoke(app, ["run", opt, v])
            assert res.exit_code == 2, (opt, v, res.output)
            assert opt in res.output and "finite" in res.output


def test_a_geometry_off_the_grid_is_refused_unless_asked_for():
    from world.main import build_scenario, parse_args

    for cmd in (["run", "--track", "60"], ["run", "--speed", "130"]):
        res = CliRunner().invoke(app, cmd)
        assert res.exit_code == 2 and "not on the paper's grid" in res.output and "--any-geometry" in res.output
    with pytest.raises(ValueError, match="--track 60 is not on the paper's grid"):
        build_scenario(parse_args(["--track", "60"]))
    sc = build_scenario(parse_args(["--track", "60", "--speed", "130", "--any-geometry"]))
    assert sc.aircraft[1].track_deg == pytest.approx(60.0)
    # the same for the encounters of a table and of the bound
    for cmd in (["table", "--encounters", "90/120,60/120", "--out", "unused"],
                ["bound", "--encounters", "90/130", "--out", "unused"]):
        res = CliRunner().invoke(app, cmd)
        assert res.exit_code == 2 and "not on the paper's grid" in res.output and "--any-geometry" in res.output, res.output
    from daa.table import encounters_named

    assert encounters_named("60/130", any_geometry=True) == [(60.0, 130.0)]
    assert encounters_named("90/120,180/140") == [(90.0, 120.0), (180.0, 140.0)]


def test_daa_world_refuses_grid_options_beside_a_scenario_naming_them():
    from world.main import build_scenario, main, parse_args

    p = str(Path(__file__).resolve().parents[1] / "scenarios" / "paper_90deg_120kt_partial.toml")
    with pytest.raises(ValueError, match="--track, --delay would be ignored"):
        build_scenario(parse_args(["--scenario", p, "--track", "45", "--delay", "slow"]))
    assert main(["--scenario", p, "--logic", "acasxu"]) == 2
    sc = build_scenario(parse_args(["--scenario", p, "--seed", "4", "--duration", "100"]))  # these two apply to a file
    assert sc.seed == 4 and sc.duration_s == 100


def test_scenario_file_with_grid_options_is_refused_naming_them(tmp_path):
    p = Path(__file__).resolve().parents[1] / "scenarios" / "paper_90deg_120kt_partial.toml"
    res = CliRunner().invoke(app, ["run", "--scenario", str(p), "--logic", "acasxu", "--delay", "slow"])
    assert res.exit_code == 2
    assert "--logic" in res.output and "--delay" in res.output and "ignored" in res.output


@pytest.mark.needs_acasxu
def test_run_results_say_what_made_them(tmp_path):
    import json

    out = tmp_path / "r.json"
    res = CliRunner().invoke(app, ["run", "--logic", "acasxu", "--track", "180", "--out", str(out)])
    assert res.exit_code == 0, res.output
    p = json.loads(out.read_text())["provenance"]
    assert p["package"] == "daa-mpc" and p["version"] and p["created_utc"].endswith("+00:00")
    assert p["libraries"]["casadi"] and p["libraries"]["numpy"]
    assert len(p["acasxu_sha256sums_sha256"]) == 64  # the network set in use is pinned
    assert p["git"]["commit"] is None or len(p["git"]["commit"]) == 40
    # the machine too: the same code and seed differ in the last bits on another CPU or BLAS kernel
    m = p["machine"]
    assert m["cpu"] and m["arch"] and isinstance(m["numpy_simd"], list)
    assert m["blas"] and all(b["internal_api"] and b["architecture"] for b in m["blas"]), m


@pytest.mark.needs_acasxu
def test_run_out_with_trajectories_recomputes_the_metrics(tmp_path):
    import json

    import numpy as np

    from world import metrics

    out = tmp_path / "r.json"
    res = CliRunner().invoke(app, ["run", "--logic", "acasxu", "--track", "180", "--out", str(out), "--trajectories"])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    tr = d["trajectory"]["aircraft"]
    assert len(d["trajectory"]["t_s"]) == 601 and len(tr["2"]["issued_rad_s"]) == 600
    for i, ac in tr.items():  # a user can recompute a metric from the file alone
        flown = np.column_stack([ac["x_m"], ac["y_m"]])
        planned = np.column_stack([ac["planned_x_m"], ac["planned_y_m"]])
        assert metrics.additional_flight_distance(flown, planned) == pytest.approx(d["afd_by_aircraft"][i], abs=1e-6)
    h = np.diff(tr["2"]["sigma_rad"])  # the unicycle: heading change = command in effect x 1 s
    assert np.allclose(h, tr["2"]["applied_rad_s"], atol=1e-12)
    assert CliRunner().invoke(app, ["run", "--trajectories"]).exit_code == 2  # no --out: refused


def test_every_command_has_version(capsys):
    from agent.main import main as agent_main
    from world.main import main as world_main

    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.startswith("daa ")
    from world.sitl.main import main as sitl_main

    for prog, fn in (("daa-world", world_main), ("daa-agent", agent_main), ("daa-sitl", sitl_main)):
        assert fn(["--version"]) == 0 and capsys.readouterr().out.startswith(prog + " ")
        assert fn(["--no-such-option"]) == 2  # a usage error, as click (typer) reports it for `daa` too
        assert fn(["-h"]) == 0 and "Usage: " + prog in capsys.readouterr().out
    assert CliRunner().invoke(app, ["-h"]).exit_code == 0 and CliRunner().invoke(app, ["run", "-h"]).exit_code == 0


def test_no_help_lists_a_value_for_an_on_off_flag(capsys):
    """Every command's help, the help flag included: flags are listed without click's <bool>."""
    from agent.main import main as agent_main
    from world.main import main as world_main
    from world.sitl.main import main as sitl_main

    helps = [CliRunner().invoke(app, [*cmd, "--help"], terminal_width=200).output
             for cmd in ([], ["run"], ["table"], ["figures"], ["bound"], ["keys"], ["review"], ["merge-recordings"])]
    for fn in (world_main, agent_main, sitl_main):
        assert fn(["--help"]) == 0
        helps.append(capsys.readouterr().out)
    assert all("--help" in h for h in helps)
    assert [h for h in helps if "<bool>" in h] == []


def test_the_manual_s_scenario_example_is_a_valid_scenario(tmp_path):
    import re
    from pathlib import Path

    from world.scenario import load_scenario

    readme = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    block = re.search(r"```toml\n(.*?)```", readme, re.S).group(1)
    f = tmp_path / "example.toml"
    f.write_text(block)
    sc = load_scenario(f)
    assert sc.name == "paper-90deg-120kt-partial" and [a.id for a in sc.aircraft] == [1]
    assert "aircraft.1 (id 2)" in readme  # the error naming the page describes


def test_run_shows_progress_on_a_terminal_only(tmp_path):
    import os
    import pty
    import subprocess
    import sys

    src = (Path(__file__).resolve().parents[1] / "scenarios" / "paper_90deg_120kt_partial.toml").read_text()
    f = tmp_path / "short.toml"
    f.write_text(src.replace("duration_s = 600.0", "duration_s = 40.0"))
    assert "duration_s = 40.0" in f.read_text()
    env = {**os.environ, "TERM": "xterm", "COLUMNS": "100"}
    master, slave = pty.openpty()
    p = subprocess.run([sys.executable, "-m", "daa.cli", "run", "--scenario", str(f)],
                       stdout=subprocess.PIPE, stderr=slave, env=env, timeout=300)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    assert p.returncode == 0 and b"LDWC" in p.stdout
    assert b"t = " in seen and b"/ 40 s" in seen  # the bar, on the terminal
    piped = subprocess.run([sys.executable, "-m", "daa.cli", "run", "--scenario", str(f)], capture_output=True,
                           env=env, timeout=300)
    assert piped.returncode == 0 and b"t = " not in piped.stderr  # no bar into a pipe


def test_every_shipped_scenario_loads_and_has_a_name_of_its_own():
    from world.scenario import load_scenario

    files = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
    names = [load_scenario(f).name for f in files]
    assert len(files) >= 6 and len(set(names)) == len(names), names


def test_a_missing_network_folder_is_named_as_the_user_gave_it(tmp_path):
    import os
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "daa.cli", "run", "--logic", "acasxu"]
    env = {**os.environ, "DAA_ACASXU_DIR": str(tmp_path / "absent")}
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("no such folder") == 1, r.stderr
    assert f"DAA_ACASXU_DIR (environment): no such folder: {tmp_path / 'absent'}" in r.stderr
    r = subprocess.run([*cmd, "--acasxu-dir", str(tmp_path / "nope")], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and f"--acasxu-dir: no such folder: {tmp_path / 'nope'}" in r.stderr, r.stderr

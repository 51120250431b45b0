"""Help texts reflow to the terminal's width (issue 30): a docstring's paragraph is one paragraph in
``--help``, not the line breaks of the source file; command examples keep theirs."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from bus_schemas.cli_app import reflow

BIN = Path(sys.executable).parent


def test_a_paragraph_is_joined_and_an_example_is_kept():
    doc = """Title line.

    First paragraph, broken
    in the source.

        daa run --track 90
        daa table
    """
    assert reflow(doc) == "Title line.\n\nFirst paragraph, broken in the source.\n\n    daa run --track 90\n    daa table"


def test_a_command_help_wraps_at_the_terminal_width_not_at_the_source_line():
    out = subprocess.run([str(BIN / "daa"), "table", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "250"}, timeout=60).stdout
    # in the docstring, "an" ends a source line and "interrupted" starts the next
    assert "metrics); an interrupted table (Ctrl-C, kill) resumes" in out


# the slow imports (casadi, numba: seconds on a loaded machine); zenoh is not among them (4 ms)
HEAVY = ("casadi", "jsbsim", "dask", "distributed", "rerun", "rerun_sdk", "pymavlink", "numba", "matplotlib", "daqp")


def _imports_of(argv: list[str]) -> tuple[int, set[str]]:
    """Exit code and top-level modules imported by a command line that is refused (python -X importtime)."""
    p = subprocess.run([sys.executable, "-X", "importtime", str(BIN / argv[0]), *argv[1:]], capture_output=True,
                       text=True, timeout=120)
    mods = {line.split("|")[-1].strip().split(".")[0] for line in p.stderr.splitlines() if line.startswith("import time:")}
    return p.returncode, mods


def test_a_bad_option_is_refused_before_the_heavy_imports():
    for argv in (["daa", "run", "--bogus"], ["daa", "table", "--bogus"], ["daa", "fly", "--bogus"],
                 ["daa-world", "--bogus"], ["daa-agent", "--bogus"], ["daa-sitl", "--bogus"]):
        code, mods = _imports_of(argv)
        assert code == 2, argv
        assert not mods & set(HEAVY), (argv, sorted(mods & set(HEAVY)))

"""The exit codes of every command of the project (`daa`, `daa-world`, `daa-agent`, `daa-sitl`),
one table for all four (docs/commands.md, "Exit codes"). A script may trust a result only on OK."""
from __future__ import annotations

OK = 0  # done; the results are clean
FAILED = 1  # the run or the process failed (what was computed before is written, marked failed)
BAD_INPUT = 2  # a bad option, scenario, logic setting, credential or missing file, named on stderr
DEGRADED = 3  # finished and written, but not a clean run of the logic: commands clipped, refused or
# missed, solver fallbacks, SITL guidance missed (the results say which)
NO_AGENTS = 4  # daa-world: an aircraft's agent did not join in time; daa-agent --id auto: no aircraft left
INTERRUPTED = 130  # SIGINT (Ctrl-C): 128 + 2, as a shell reports it; partial results written
TERMINATED = 143  # SIGTERM: 128 + 15 (`daa table` / sweeps; the other commands treat it as SIGINT)

TABLE = (
    (OK, "done; the results are clean"),
    (FAILED, "the run or a process failed (what was computed is written, marked failed)"),
    (BAD_INPUT, "bad input: an option, a scenario, a logic setting, credentials, a missing file (named)"),
    (DEGRADED, "finished and written, but degraded: commands clipped, refused or missed, solver fallbacks"),
    (NO_AGENTS, "daa-world: an agent did not join in time; daa-agent --id auto: every aircraft taken"),
    (INTERRUPTED, "interrupted by SIGINT (partial results written)"),
    (TERMINATED, "terminated by SIGTERM (daa table: finished runs kept)"),
)

"""The layout of a run's Rerun recording: the contract between the processes that record a run.

The world (``world/recording.py``) and every agent (``agent/recording.py``) log into the same
recording: the same application id, the recording id = the run id, one timeline ``sim_time``
(seconds of simulated time, a duration timeline) and the entity paths below. In-process they
share one stream; in a distributed run each process writes its own ``.rrd`` and the files are
merged (``daa merge-recordings``) or opened together (the viewer joins files with the same
recording id into one recording).

Pure strings: importing this module does not import Rerun.

Units: metres and seconds; turn rates are logged in deg/s (positive = left turn), and every
series that carries them says so in its name.
"""
from __future__ import annotations

APPLICATION_ID = "daa-mpc"
TIMELINE = "sim_time"  # duration timeline, seconds of simulated time

SETTINGS = "settings"  # static TextDocument (markdown): scenario, seed, delays, run id
MAP = "map"  # 2D map, ENU metres (x east, y north)
SEPARATION = "separation"  # time series, m
STATUS = "status"  # time series, 0/1
COMMANDS = "commands"  # time series, deg/s
AGENTS = "agents"  # per-agent text logs (status, advisory changes)

_PALETTE = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207)]


def colour(ac_id: int, alpha: int = 255) -> tuple[int, int, int, int]:
    """The aircraft's colour (RGBA) in every view, the same in the world's and the agents' files."""
    return (*_PALETTE[(int(ac_id) - 1) % len(_PALETTE)], alpha)


def aircraft(ac_id: int) -> str:
    return f"{MAP}/aircraft/{int(ac_id)}"


# -- written by the world ---------------------------------------------------------------------------
def trail(ac_id: int) -> str:
    """LineStrips2D: the true track flown so far (one strip, updated every step)."""
    return f"{aircraft(ac_id)}/trail"


def position(ac_id: int) -> str:
    """Points2D: the true position now."""
    return f"{aircraft(ac_id)}/position"


def planned_route(ac_id: int) -> str:
    """LineStrips2D, static: the planned (unmodified) trajectory of the whole run."""
    return f"{aircraft(ac_id)}/planned_route"


def separation(pair: str) -> str:
    """Scalars: horizontal separation of the pair "i-j" (m)."""
    return f"{SEPARATION}/{pair}"


def loss_of_well_clear(pair: str) -> str:
    """Scalars: 1 while the pair is in loss of DAA well clear (DO-365), else 0."""
    return f"{STATUS}/{pair}/loss_of_well_clear"


def nmac(pair: str) -> str:
    """Scalars: 1 while the pair is in NMAC, else 0."""
    return f"{STATUS}/{pair}/nmac"


def command_issued(ac_id: int) -> str:
    """Scalars (deg/s): the command the world took as issued at t (received, or the last one held)."""
    return f"{COMMANDS}/ac{int(ac_id)}/issued"


def command_in_effect(ac_id: int) -> str:
    """Scalars (deg/s): the command acting over [t, t+dt), i.e. the one issued a delay earlier."""
    return f"{COMMANDS}/ac{int(ac_id)}/in_effect"


# -- written by each agent --------------------------------------------------------------------------
def plan(ac_id: int) -> str:
    """LineStrips2D: the aircraft's own plan (MPC state sequence) decided at t."""
    return f"{aircraft(ac_id)}/plan"


def predictions(ac_id: int) -> str:
    """LineStrips2D: the neighbours' paths as this aircraft predicted them at t (one strip each)."""
    return f"{aircraft(ac_id)}/predictions"


def command_sent(ac_id: int) -> str:
    """Scalars (deg/s): the command the agent decided and sent at t."""
    return f"{COMMANDS}/ac{int(ac_id)}/sent_by_agent"


def agent_log(ac_id: int) -> str:
    """TextLog: the agent's status / advisory, logged when it changes."""
    return f"{AGENTS}/ac{int(ac_id)}/status"

"""The logic interface: what every avoidance logic is given, what it returns, and how it is built.

A logic is registered by name (``bus_schemas.logics``: built in, or from a package's ``daa.logics``
entry point) with a settings model and a factory. When the world configures an aircraft, its agent
looks the logic up, checks ``AgentConfig.settings`` with that model, and calls
``factory(setup, settings)``; the object returned is asked once a tick (1 Hz, paper §II-A) to
``decide``. The same object flies in-process (``daa run``, ``daa table``), as a distributed agent
(``daa-agent``) and behind an autopilot (``daa-agent --autopilot``): the agent around it does the
transport, the delays and the recording.

Each tick the logic is given
- ``own``: the aircraft's own state (``agent.types.OwnState``: t, x, y, sigma, speed; SI, ENU,
  sigma counter-clockwise from east), from the world or from its autopilot's telemetry;
- ``tracks``: its estimate of each neighbour the world reports (``agent.types.Track``: noisy position
  and velocity, and, if the logic reads intents, the neighbour's next waypoint, published plan and
  queued commands, each published before this tick).

It returns a ``agent.types.Decision``: the turn rate to command now (rad/s, positive = left; the
world clips it to the aircraft's limit, counts the clipping and applies it after the response
delay), and optionally its planned states (published as its plan when ``publishes_plan``) and an
``info`` dict (``status`` and ``solve_time_s`` travel with the command; the rest is recorded).

``examples/daa-geometric`` is a complete third-party logic in 60 lines.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from agent.types import Decision, OwnState, Pose, Track
from bus_schemas import messages as msg
from bus_schemas.logic_settings import LogicSettings
from bus_schemas.logics import LogicError, logic_spec, validate_settings
from bus_schemas.vocabulary import NO_LOGIC


@runtime_checkable
class Logic(Protocol):
    """An avoidance logic, one per aircraft; ``decide`` is called once a tick, in time order.

    Optional attributes, read when present:
    - ``reads_tracks`` (default True): False for a logic that flies blind (no observations asked);
    - ``reads_intents`` (default False): True to be given the neighbours' published intents;
    - ``publishes_plan`` (default False): True to publish ``Decision.plan_states`` as its plan;
    - ``route`` (an ``agent.route.RouteTracker``): its ``index`` is published as the next waypoint;
    - ``queue``: the commands issued and not yet acting, published as queued turn rates;
    - ``sense``, ``sense_since``: the horizontal sense of the resolution it flies (+1 left, -1 right,
      0 none) and when it took it, published for coordination (``Track.sense`` on the other side);
    - ``passing_sides()``: the passing sides it keeps, as ``(other id, orientation, t_hat x, t_hat y,
      since)`` (``bus_schemas.messages.PassingSide``), published for coordination (``Track.side`` on
      the other side: the one kept against it).
    """

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision: ...


@dataclass(frozen=True)
class LogicSetup:
    """What a logic is told of its aircraft when it is built (from the world's ``AgentConfig``)."""

    ac_id: int
    speed: float  # m/s, constant (paper §II-A)
    initial: Pose  # where the aircraft starts (m, m, rad)
    route: tuple[Pose, ...]  # its waypoints, in order
    max_turn_rate: float  # rad/s, the aircraft's limit
    policy: str  # the delay policy it is to follow (bus_schemas.vocabulary.POLICIES)
    nominal_delay_s: float  # the response delay it may assume (s)
    on_autopilot: bool = False  # flown by an autopilot (the world sent a frame origin), not the unicycle

    @classmethod
    def of(cls, cfg: msg.AgentConfig) -> "LogicSetup":
        return cls(cfg.ac_id, float(cfg.speed), Pose(cfg.initial.x, cfg.initial.y, cfg.initial.sigma),
                   tuple(Pose(w.x, w.y, w.sigma) for w in cfg.route), float(cfg.max_turn_rate), cfg.policy,
                   float(cfg.nominal_delay_s), cfg.origin is not None)


def _factory(name: str, path: str):
    module, _, attr = path.partition(":")
    try:
        obj = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as err:
        raise LogicError(f"logic {name}: its factory {path!r} cannot be imported: {type(err).__name__}: {err}") from None
    return obj


def build_logic(cfg: msg.AgentConfig) -> Logic:
    """The logic of ``cfg``, built by its registered factory; an unequipped aircraft follows its route.
    Raises LogicError (an unknown logic, settings it refuses) or whatever the factory raises."""
    name = cfg.logic if cfg.equipped else NO_LOGIC
    spec = logic_spec(name)
    settings: LogicSettings = validate_settings(name, cfg.settings if cfg.equipped else {})
    logic = _factory(name, spec.factory)(LogicSetup.of(cfg), settings)
    if not callable(getattr(logic, "decide", None)):
        raise LogicError(f"logic {name}: its factory returned {type(logic).__name__}, which has no decide()")
    return logic

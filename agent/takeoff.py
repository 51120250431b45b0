"""Getting a real autopilot airborne over MAVLink, then into GUIDED (issue 29).

The sequence a real ArduPlane SITL took (``../shared/docs/arduplane-guided.md``): wait for its
heartbeat; ask for telemetry at 10 Hz (``MAV_CMD_SET_MESSAGE_INTERVAL``); set ``AIRSPEED_CRUISE``
and ``TKOFF_ALT``; wait for a 3-D GPS fix and the EKF's flags 0x1F; TAKEOFF mode (custom mode 13);
arm (``MAV_CMD_COMPONENT_ARM_DISARM``), again every ``ARM_RETRY_S`` if refused (the first try after
the EKF is ready can fail, "Gyros inconsistent"), at most ``ARM_TRIES`` times; wait until it has
climbed to ``READY_SHARE`` of TKOFF_ALT; GUIDED, holding its course.

Every wait has a limit; each failure raises ``TakeoffFailed`` naming what did not happen (never a
fix, arming refused and the autopilot's last words, no climb, silence).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from agent.autopilot import AutopilotLink, mav

TAKEOFF = 13  # ArduPlane custom mode number (ArduPlane/mode.h)
EKF_READY = 0x1F  # attitude, horizontal and vertical velocity, relative and absolute horizontal position
GPS_3D = 3  # GPS_FIX_TYPE_3D_FIX
ARM_RETRY_S = 2.0  # s between arm attempts (the facts doc: a retry 2 s later was accepted)
ARM_TRIES = 5
READY_SHARE = 0.9  # airborne once this share of TKOFF_ALT is climbed (the real one reached 90 of 100 m)
TELEMETRY_IDS = ("GLOBAL_POSITION_INT", "VFR_HUD", "ATTITUDE", "GPS_RAW_INT", "EKF_STATUS_REPORT")
TELEMETRY_HZ = 10.0


class TakeoffFailed(RuntimeError):
    """The autopilot could not be got airborne and into GUIDED; the message says what failed."""


@dataclass(frozen=True)
class TakeoffPlan:
    cruise_mps: float = 25.0  # AIRSPEED_CRUISE (the facts doc's flight)
    takeoff_alt_m: float = 100.0  # TKOFF_ALT, m above home
    fix_timeout_s: float = 60.0  # autopilot seconds to a fix and a ready EKF (the real one: about 20 at speed-up 1)
    climb_timeout_s: float = 120.0  # autopilot seconds from armed to READY_SHARE of TKOFF_ALT (real: 18)
    ack_timeout_s: float = 5.0


def get_airborne(link: AutopilotLink, plan: TakeoffPlan = TakeoffPlan(), step=None) -> None:
    """From a heartbeat to GUIDED in the air (module docstring). ``step``: called while waiting (a
    simulator on the same clock). An aircraft already armed and above READY_SHARE of the climb is
    only switched to GUIDED."""
    if link.target is None:
        raise TakeoffFailed("no heartbeat from the autopilot: connect() first")
    for name in TELEMETRY_IDS:
        _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, plan, step,
                 float(getattr(mav, f"MAVLINK_MSG_ID_{name}")), 1e6 / TELEMETRY_HZ)
    airborne = lambda: link.armed and (link.relative_alt_m or 0.0) >= READY_SHARE * plan.takeoff_alt_m  # noqa: E731
    if not airborne():
        for pname, value in (("AIRSPEED_CRUISE", plan.cruise_mps), ("TKOFF_ALT", plan.takeoff_alt_m)):
            link.link.mav.param_set_send(*link.target, pname.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32)
        if not _wait_autopilot(link, lambda: link.gps_fix_type >= GPS_3D and link.ekf_flags & EKF_READY == EKF_READY,
                               plan.fix_timeout_s, step):
            raise TakeoffFailed(f"no GPS fix within {plan.fix_timeout_s:g} s of the autopilot's clock "
                                f"(fix type {link.gps_fix_type}, EKF flags 0x{link.ekf_flags:02X})")
        if _command(link, mav.MAV_CMD_DO_SET_MODE, plan, step, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, TAKEOFF) \
                != mav.MAV_RESULT_ACCEPTED:
            raise TakeoffFailed(f"the autopilot refused TAKEOFF mode (acks {link.acks})")
        _arm(link, plan, step)
        if not _wait_autopilot(link, airborne, plan.climb_timeout_s, step):
            raise TakeoffFailed(f"climbed to {link.relative_alt_m or 0.0:.0f} m only, within "
                                f"{plan.climb_timeout_s:g} s (TKOFF_ALT {plan.takeoff_alt_m:g} m)")
    if not link.wait_fix(plan.ack_timeout_s, step):
        raise TakeoffFailed("airborne but no position from the autopilot")
    if not link.set_guided(plan.ack_timeout_s, step, hold=True):
        raise TakeoffFailed(f"the autopilot refused GUIDED (acks {link.acks})")


def _arm(link: AutopilotLink, plan: TakeoffPlan, step) -> None:
    for attempt in range(1, ARM_TRIES + 1):
        link.last_text = ""
        result = _command(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, plan, step, 1.0)
        if result == mav.MAV_RESULT_ACCEPTED and _wait_autopilot(link, lambda: link.armed, plan.ack_timeout_s, step):
            return
        if attempt < ARM_TRIES:
            t_next = (link.boot_s or 0.0) + ARM_RETRY_S
            _wait_autopilot(link, lambda: (link.boot_s or 0.0) >= t_next, ARM_RETRY_S + plan.ack_timeout_s, step)
    raise TakeoffFailed(f"the autopilot refused to arm {ARM_TRIES} times (last result {result}"
                        + (f": {link.last_text!r})" if link.last_text else ")"))


def _command(link: AutopilotLink, command: int, plan: TakeoffPlan, step, *params: float) -> int:
    link.acks.pop(command, None)
    p = list(params) + [0.0] * (7 - len(params))
    link.link.mav.command_long_send(*link.target, command, 0, *p)
    if not link._wait(lambda: command in link.acks, plan.ack_timeout_s, step):
        raise TakeoffFailed(f"no answer to command {command} within {plan.ack_timeout_s:g} s: the autopilot is silent")
    return link.acks[command]


def _wait_autopilot(link: AutopilotLink, done, timeout_s: float, step) -> bool:
    """Wait for ``done`` up to ``timeout_s`` of the autopilot's clock (its time_boot_ms); raise if it
    goes silent (no heartbeat for the link timeout) meanwhile."""
    start = None
    while True:
        link.poll()
        if done():
            return True
        if link.boot_s is not None:
            start = link.boot_s if start is None else start
            if link.boot_s - start >= timeout_s:
                return False
        if link.last_heartbeat is not None and not link.link_ok():
            raise TakeoffFailed("the autopilot went silent (no heartbeat for 3 s)")
        if step is not None:
            step()
        else:
            time.sleep(0.005)

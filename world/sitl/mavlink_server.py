"""The MAVLink side of ``daa-sitl``: the subset of ArduPlane's GUIDED interface an agent uses.

Implemented as ArduPlane implements it (ArduPlane ``GCS_Mavlink.cpp``,
``handle_command_int_guided_slew_commands``, and ``mode_guided.cpp``), MAVLink 2:

* HEARTBEAT at 1 Hz: fixed wing, ArduPilot autopilot, custom mode = the ArduPlane mode number;
* telemetry at ``TELEMETRY_HZ``: GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD;
* MAV_CMD_DO_SET_MODE (COMMAND_LONG or COMMAND_INT; param2 = custom mode) and SET_MODE: only the
  modes we fly (``MODES``); another mode is DENIED;
* MAV_CMD_GUIDED_CHANGE_HEADING: param1 heading type (0 course over ground, 1 heading), param2
  target heading in [0, 360) deg, param3 centripetal acceleration limit (m/s^2, at least 0.05):
  FAILED outside GUIDED, DENIED for a bad heading or type; the turn is flown at a bank of at most
  atan(a / g), so at most a / V (``vehicle.FixedWingSim``);
* MAV_CMD_GUIDED_CHANGE_SPEED: param1 speed type (0 airspeed), param2 target (m/s);
  MAV_CMD_GUIDED_CHANGE_ALTITUDE: param3 climb rate (ignored: our altitude hold sets its own),
  z = target altitude (m, above mean sea level); both FAILED outside GUIDED;
* every other command: COMMAND_ACK with MAV_RESULT_UNSUPPORTED, never silence.

Everything received is answered or ignored by type; nothing a peer sends can stop the vehicle
(a malformed packet is dropped by pymavlink's parser, counted in ``bad_packets``).
"""
from __future__ import annotations

import math
import os
from collections import deque

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 framing

from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink

TELEMETRY_HZ = 10.0  # ours; the issue asks for >= 4 Hz
HEARTBEAT_HZ = 1.0  # MAVLink convention
# ArduPlane flight mode numbers (ArduPlane/mode.h, enum Mode::Number)
MODE_AUTO, MODE_GUIDED = 10, 15
MODES = {MODE_AUTO: "AUTO", MODE_GUIDED: "GUIDED"}
MIN_ACCEL_LIMIT = 0.05  # m/s^2: ArduPlane floors param3 at this (MAX(packet.param3, 0.05f))
HEADING_TYPE_COG, HEADING_TYPE_HEADING = 0, 1  # MAVLink HEADING_TYPE
SPEED_TYPE_AIRSPEED = 0  # MAVLink SPEED_TYPE


class GuidedEndpoint:
    """Answers one MAVLink link for one ``FixedWingSim``; call ``service(now)`` often."""

    def __init__(self, url: str, vehicle, *, system_id: int = 1, component_id: int = 1, mode: int = MODE_AUTO,
                 delay_s: float = 0.0, signing_key: bytes | None = None):
        """``delay_s``: the aircraft's response delay, applied between an accepted GUIDED command
        and its effect (simulated time; 0 applies it at once). The ACK is sent at once."""
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"delay must be a finite number of seconds >= 0, got {delay_s!r}")
        self.v = vehicle
        self.delay_s = float(delay_s)
        self.pending: deque = deque()  # (simulated time to act, setter, value)
        self.guidance = 0  # GUIDED_CHANGE_HEADING commands accepted (the world counts them per tick)
        self.link = mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id,
                                               dialect="ardupilotmega", autoreconnect=True)
        if signing_key is not None:  # MAVLink 2 signing: unsigned or wrongly signed commands are dropped
            self.link.setup_signing(signing_key, sign_outgoing=True)
        self.mode = mode
        self.acks: list[tuple[int, int]] = []  # (command, result) sent, for logs and tests
        self.bad_packets = 0
        self.silenced = False  # tests: stop sending (a link loss)
        self._next_hb = 0.0
        self._next_tel = 0.0

    # -- sending -------------------------------------------------------------------------------
    def service(self, now: float, wall: float | None = None) -> None:
        """Handle what has arrived, apply the guidance now due, and send what is due at simulated
        time ``now``. ``wall``: heartbeats on this clock instead (a world that waits between steps
        must still look alive to the agent)."""
        self._receive()
        while self.pending and self.pending[0][0] <= self.v.t + 1e-9:
            _, setter, args = self.pending.popleft()
            setter(*args)
        if self.silenced:
            return
        hb_now = now if wall is None else wall
        if hb_now >= self._next_hb:
            self._next_hb = hb_now + 1.0 / HEARTBEAT_HZ
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
            if self.mode == MODE_GUIDED:
                base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
            self.link.mav.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                         self.mode, mav.MAV_STATE_ACTIVE)
        if now >= self._next_tel:
            self._next_tel = now + 1.0 / TELEMETRY_HZ
            self._telemetry()

    def send_telemetry(self) -> None:
        """Telemetry of this instant, now (besides the periodic one)."""
        if not self.silenced:
            self._telemetry()

    def _telemetry(self) -> None:
        v = self.v
        ms = int(v.t * 1000) & 0xFFFFFFFF
        vn, ve, vd = v.v_ned
        roll, pitch, yaw = v.attitude
        p, q, r = v.rates
        hdg_deg = math.degrees(yaw) % 360.0
        self.link.mav.global_position_int_send(
            ms, int(round(v.lat_deg * 1e7)), int(round(v.lon_deg * 1e7)), int(round(v.alt_m * 1000)),
            int(round(v.alt_m * 1000)), _cm(vn), _cm(ve), _cm(vd), int(round(hdg_deg * 100)) % 36000)
        self.link.mav.attitude_send(ms, roll, pitch, yaw, p, q, r)
        thr = int(round(100 * float(v.fdm["fcs/throttle-cmd-norm[0]"])))
        self.link.mav.vfr_hud_send(v.airspeed, v.groundspeed, int(round(hdg_deg)) % 360, thr, v.alt_m, -vd)

    # -- receiving -----------------------------------------------------------------------------
    def _receive(self) -> None:
        while True:
            m = self.link.recv_match(blocking=False)
            if m is None:
                return
            kind = m.get_type()
            if kind == "BAD_DATA":
                self.bad_packets += 1
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                self._ack(m.command, self._command(m, kind))
            elif kind == "SET_MODE":
                self._ack(mav.MAV_CMD_DO_SET_MODE, self._set_mode(m.custom_mode))

    def _ack(self, command: int, result: int) -> None:
        self.acks.append((command, result))
        if not self.silenced:
            self.link.mav.command_ack_send(command, result)

    def _set_mode(self, custom_mode) -> int:
        mode = int(custom_mode) if math.isfinite(float(custom_mode)) else -1
        if mode not in MODES:
            return mav.MAV_RESULT_DENIED
        self.mode = mode
        return mav.MAV_RESULT_ACCEPTED

    def _command(self, m, kind: str) -> int:
        c = m.command
        if c == mav.MAV_CMD_DO_SET_MODE:
            return self._set_mode(m.param2)
        if c not in (mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_CMD_GUIDED_CHANGE_SPEED,
                     mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
            return mav.MAV_RESULT_UNSUPPORTED
        if self.mode != MODE_GUIDED:
            return mav.MAV_RESULT_FAILED  # as ArduPlane: the slew commands act in GUIDED only
        p1, p2, p3 = float(m.param1), float(m.param2), float(m.param3)
        if not all(math.isfinite(x) for x in (p1, p2, p3)):
            return mav.MAV_RESULT_DENIED
        if c == mav.MAV_CMD_GUIDED_CHANGE_HEADING:
            if not 0.0 <= p2 < 360.0 or int(p1) not in (HEADING_TYPE_COG, HEADING_TYPE_HEADING):
                return mav.MAV_RESULT_DENIED
            self._later(self.v.set_course, math.radians(p2), max(p3, MIN_ACCEL_LIMIT))
            self.guidance += 1
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_GUIDED_CHANGE_SPEED:
            if int(p1) != SPEED_TYPE_AIRSPEED or p2 <= 0.0:
                return mav.MAV_RESULT_DENIED
            self._later(self.v.set_airspeed, p2)
            return mav.MAV_RESULT_ACCEPTED
        z = float(m.z) if kind == "COMMAND_INT" else float(m.param7)
        if not math.isfinite(z):
            return mav.MAV_RESULT_DENIED
        self._later(self.v.set_altitude, z)
        return mav.MAV_RESULT_ACCEPTED

    def _later(self, setter, *args) -> None:
        if self.delay_s == 0.0:
            setter(*args)
        else:
            self.pending.append((self.v.t + self.delay_s, setter, args))

    def close(self) -> None:
        self.link.close()


def _cm(v_mps: float) -> int:
    return max(-32768, min(32767, int(round(v_mps * 100))))

"""The MAVLink side of ``daa-sitl``: the subset of ArduPlane's GUIDED interface an agent uses.

Replies and latching as a real ArduPlane 4.7 answers them (``../shared/docs/arduplane-guided.md``;
its source: ``GCS_MAVLink_Plane.cpp`` ``handle_command_int_guided_slew_commands``,
``handle_command_int_do_reposition``, ``mode_guided.cpp``), MAVLink 2:

* HEARTBEAT at 1 Hz: fixed wing, ArduPilot autopilot, custom mode = the ArduPlane mode number;
* telemetry at ``TELEMETRY_HZ``: GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD;
* MAV_CMD_DO_SET_MODE (COMMAND_LONG or COMMAND_INT; param2 = custom mode) and SET_MODE: only the
  modes we fly (``MODES``); another mode is DENIED. Entering GUIDED circles the present position
  (``ModeGuided::_enter``); any mode change ends a heading override;
* MAV_CMD_GUIDED_CHANGE_HEADING (COMMAND_INT or COMMAND_LONG): param1 heading type (0 course over
  ground, 1 heading, 2 ``HEADING_TYPE_DEFAULT``: the override ends), param2 target in [0, 360) deg,
  param3 centripetal acceleration limit (m/s^2, floored at 0.05): FAILED outside GUIDED, DENIED for
  a bad heading or type. The override latches: it is flown until HEADING_TYPE_DEFAULT,
  DO_REPOSITION or a mode change;
* MAV_CMD_GUIDED_CHANGE_SPEED: param1 speed type (0 airspeed), param2 target (m/s): DENIED outside
  the airframe's airspeed range; MAV_CMD_GUIDED_CHANGE_ALTITUDE (COMMAND_INT): z the target in the
  command's frame (GLOBAL: above mean sea level; GLOBAL_RELATIVE_ALT: above home), z <= 0 or
  another frame DENIED; both FAILED outside GUIDED;
* MAV_CMD_DO_REPOSITION as COMMAND_INT (x, y = lat, lon in 1e-7 deg; z altitude in its frame): the
  guided waypoint, ending a heading override; outside GUIDED it needs flags bit 0
  (``MAV_DO_REPOSITION_FLAGS_CHANGE_MODE``, then GUIDED is entered) or it FAILS. As COMMAND_LONG:
  UNSUPPORTED (location commands must be COMMAND_INT);
* MISSION_ITEM_INT with current = 2 (a guided waypoint): MISSION_ACK ACCEPTED; the waypoint is set
  but, while a heading override is active, not flown;
* SET_POSITION_TARGET_GLOBAL_INT: no reply; only its altitude is used;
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
MODE_AUTO, MODE_TAKEOFF, MODE_GUIDED = 10, 13, 15
MODES = {MODE_AUTO: "AUTO", MODE_TAKEOFF: "TAKEOFF", MODE_GUIDED: "GUIDED"}
GPS_FIX_3D = 3  # GPS_FIX_TYPE_3D_FIX
PARAMS = {"TKOFF_ALT": "tkoff_alt_m", "AIRSPEED_CRUISE": "cruise_mps"}  # settable on a ground start (launch.GroundStart)
MIN_ACCEL_LIMIT = 0.05  # m/s^2: ArduPlane floors param3 at this (MAX(packet.param3, 0.05f))
HEADING_TYPE_COG, HEADING_TYPE_HEADING, HEADING_TYPE_DEFAULT = 0, 1, 2  # MAVLink HEADING_TYPE
REPOSITION_CHANGE_MODE = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
GUIDED_WAYPOINT = 2  # MISSION_ITEM_INT.current: a guided-mode waypoint
ALT_FRAMES = {"GLOBAL": "amsl", "GLOBAL_INT": "amsl", "GLOBAL_RELATIVE_ALT": "home",
              "GLOBAL_RELATIVE_ALT_INT": "home"}  # MAV_FRAME name -> what z is measured from
SPEED_TYPE_AIRSPEED = 0  # MAVLink SPEED_TYPE


class GuidedEndpoint:
    """Answers one MAVLink link for one ``FixedWingSim``; call ``service(now)`` often."""

    def __init__(self, url: str, vehicle, *, system_id: int = 1, component_id: int = 1, mode: int = MODE_AUTO,
                 delay_s: float = 0.0, signing_key: bytes | None = None, home_alt_m: float = 0.0):
        """``delay_s``: the aircraft's response delay, applied between an accepted GUIDED command
        and its effect (simulated time; 0 applies it at once). The ACK is sent at once.
        ``home_alt_m``: home's altitude above mean sea level (relative altitudes are above it)."""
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
        self.home_alt_m = float(home_alt_m)
        self.mission_acks: list[int] = []  # MISSION_ACK types sent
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
            armed = getattr(self.v, "armed", True)  # an aircraft placed in the air is armed
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            if self.mode == MODE_GUIDED:
                base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
            self.link.mav.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                         self.mode, mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY)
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
        fix = getattr(v, "has_fix", True)
        lat, lon = (int(round(v.lat_deg * 1e7)), int(round(v.lon_deg * 1e7))) if fix else (0, 0)  # no estimate yet
        self.link.mav.global_position_int_send(
            ms, lat, lon, int(round(v.alt_m * 1000)),
            int(round((v.alt_m - self.home_alt_m) * 1000)), _cm(vn), _cm(ve), _cm(vd), int(round(hdg_deg * 100)) % 36000)
        self.link.mav.attitude_send(ms, roll, pitch, yaw, p, q, r)
        self.link.mav.gps_raw_int_send(int(v.t * 1e6), GPS_FIX_3D if fix else 0, lat, lon, int(round(v.alt_m * 1000)),
                                       80, 120, int(round(100 * v.groundspeed)), int(round(hdg_deg * 100)) % 36000,
                                       12 if fix else 0)
        self.link.mav.ekf_status_report_send(0x1F if fix else 0, 0.1, 0.1, 0.1, 0.1, 0.0)
        thr = int(round(100 * v.throttle))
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
            elif kind == "PARAM_SET":
                self._param_set(m)
            elif kind == "MISSION_ITEM_INT":
                self._mission_item(m)
            elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
                self._position_target(m)

    def _ack(self, command: int, result: int) -> None:
        self.acks.append((command, result))
        if not self.silenced:
            self.link.mav.command_ack_send(command, result)

    def _set_mode(self, custom_mode) -> int:
        mode = int(custom_mode) if math.isfinite(float(custom_mode)) else -1
        if mode not in MODES:
            return mav.MAV_RESULT_DENIED
        if mode != self.mode:  # a change (ArduPlane keeps a mode asked for again); GUIDED circles where it is
            self.pending.clear()  # guidance for the old mode does not carry over
            if self.mode == MODE_TAKEOFF and hasattr(self.v, "end_takeoff"):
                self.v.end_takeoff()
            if mode == MODE_GUIDED:
                self.v.enter_guided()
            elif mode == MODE_TAKEOFF:
                if hasattr(self.v, "takeoff"):
                    self.v.takeoff()
            else:
                self.v.set_course(self.v.course, self.v.accel_limit)  # AUTO: our stand-in mission holds the course
        self.mode = mode
        return mav.MAV_RESULT_ACCEPTED

    def _alt_amsl(self, frame: int, z: float) -> float | None:
        """z in MAV_FRAME ``frame`` as metres above mean sea level; None for a frame we do not take."""
        name = mav.enums["MAV_FRAME"][frame].name.removeprefix("MAV_FRAME_") if frame in mav.enums["MAV_FRAME"] else ""
        ref = ALT_FRAMES.get(name)
        if ref is None or not math.isfinite(z):
            return None
        return z if ref == "amsl" else z + self.home_alt_m

    def _command(self, m, kind: str) -> int:
        c = m.command
        if c == mav.MAV_CMD_DO_SET_MODE:
            return self._set_mode(m.param2)
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(float(m.param1))
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return mav.MAV_RESULT_ACCEPTED  # telemetry goes at TELEMETRY_HZ whatever is asked (at least the 10 Hz asked for)
        if c == mav.MAV_CMD_DO_REPOSITION:
            return self._reposition(m) if kind == "COMMAND_INT" else mav.MAV_RESULT_UNSUPPORTED
        if c not in (mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_CMD_GUIDED_CHANGE_SPEED,
                     mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
            return mav.MAV_RESULT_UNSUPPORTED
        if c == mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE and kind != "COMMAND_INT":
            return mav.MAV_RESULT_UNSUPPORTED  # it carries a frame: COMMAND_INT only, as the facts table lists it
        if self.mode != MODE_GUIDED:
            return mav.MAV_RESULT_FAILED  # as ArduPlane: the slew commands act in GUIDED only
        p1, p2, p3 = float(m.param1), float(m.param2), float(m.param3)
        if not all(math.isfinite(x) for x in (p1, p2, p3)):
            return mav.MAV_RESULT_DENIED
        if c == mav.MAV_CMD_GUIDED_CHANGE_HEADING:
            if not 0.0 <= p2 < 360.0:
                return mav.MAV_RESULT_DENIED
            if int(p1) == HEADING_TYPE_DEFAULT:
                self._later(self.v.clear_heading)
                return mav.MAV_RESULT_ACCEPTED
            if int(p1) not in (HEADING_TYPE_COG, HEADING_TYPE_HEADING):
                return mav.MAV_RESULT_DENIED
            kind_ = "cog" if int(p1) == HEADING_TYPE_COG else "heading"
            self._later(self.v.set_course, math.radians(p2), max(p3, MIN_ACCEL_LIMIT), kind_)
            self.guidance += 1
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_GUIDED_CHANGE_SPEED:
            lo, hi = self.v.airspeed_range
            if int(p1) != SPEED_TYPE_AIRSPEED or not lo <= p2 <= hi:
                return mav.MAV_RESULT_DENIED
            self._later(self.v.set_airspeed, p2)
            return mav.MAV_RESULT_ACCEPTED
        z = float(m.z)
        alt = self._alt_amsl(int(m.frame), z)
        if alt is None or z <= 0.0:
            return mav.MAV_RESULT_DENIED
        self._later(self.v.set_altitude, alt)
        return mav.MAV_RESULT_ACCEPTED

    def _arm(self, p1: float) -> int:
        if p1 == 1.0:
            if getattr(self.v, "armed", True):
                return mav.MAV_RESULT_ACCEPTED
            why = self.v.arm()
            if why is None:
                return mav.MAV_RESULT_ACCEPTED
            if not self.silenced:
                self.link.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL, why.encode()[:50])
            return mav.MAV_RESULT_FAILED
        if p1 == 0.0:
            return mav.MAV_RESULT_FAILED  # no disarming in flight (and nothing to disarm for on the ground here)
        return mav.MAV_RESULT_DENIED

    def _param_set(self, m) -> None:
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        attr = PARAMS.get(name)
        if attr is None or not hasattr(self.v, "tkoff_alt_m") or not (math.isfinite(m.param_value) and m.param_value > 0):
            return  # as ArduPilot: an unknown parameter gets no PARAM_VALUE
        setattr(self.v, attr, float(m.param_value))
        if not self.silenced:
            self.link.mav.param_value_send(name.encode(), float(m.param_value), mav.MAV_PARAM_TYPE_REAL32, len(PARAMS), 0)

    def _reposition(self, m) -> int:
        if self.mode != MODE_GUIDED and not int(m.param2) & REPOSITION_CHANGE_MODE:
            return mav.MAV_RESULT_FAILED
        lat, lon = m.x * 1e-7, m.y * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return mav.MAV_RESULT_DENIED
        alt = self._alt_amsl(int(m.frame), float(m.z)) if float(m.z) != 0.0 else self.v.target_alt
        if alt is None:
            return mav.MAV_RESULT_DENIED
        if self.mode != MODE_GUIDED:
            self._set_mode(MODE_GUIDED)
        self._later(self._fly_to, lat, lon, alt)
        return mav.MAV_RESULT_ACCEPTED

    def _fly_to(self, lat: float, lon: float, alt: float) -> None:
        self.v.set_guided_wp(lat, lon)
        self.v.set_altitude(alt)
        self.v.clear_heading()

    def _mission_item(self, m) -> None:
        if int(m.current) != GUIDED_WAYPOINT or self.mode != MODE_GUIDED:
            result = mav.MAV_MISSION_UNSUPPORTED if int(m.current) != GUIDED_WAYPOINT else mav.MAV_MISSION_ERROR
        else:
            alt = self._alt_amsl(int(m.frame), float(m.z))
            lat, lon = m.x * 1e-7, m.y * 1e-7
            if alt is None or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                result = mav.MAV_MISSION_INVALID
            else:  # set, not flown while a heading override latches
                self._later(self.v.set_guided_wp, lat, lon)
                self._later(self.v.set_altitude, alt)
                result = mav.MAV_MISSION_ACCEPTED
        self.mission_acks.append(result)
        if not self.silenced:
            self.link.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), result, mav.MAV_MISSION_TYPE_MISSION)

    def _position_target(self, m) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: no reply; ArduPlane uses only the altitude."""
        if self.mode != MODE_GUIDED:
            return
        alt = self._alt_amsl(int(m.coordinate_frame), float(m.alt))
        if alt is not None:
            self._later(self.v.set_altitude, alt)

    def _later(self, setter, *args) -> None:
        if self.delay_s == 0.0:
            setter(*args)
        else:
            self.pending.append((self.v.t + self.delay_s, setter, args))

    def close(self) -> None:
        self.link.close()


def _cm(v_mps: float) -> int:
    return max(-32768, min(32767, int(round(v_mps * 100))))

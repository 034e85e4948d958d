"""COMMAND_LONG / COMMAND_INT as PX4 answers them: the request to the commander and the
MAV_RESULT for the COMMAND_ACK, plus the message a REQUEST_MESSAGE asks for.

Handled: COMPONENT_ARM_DISARM (400, force with param2 = 21196), DO_SET_MODE (176, PX4
main/sub mode in param2/param3), NAV_TAKEOFF (22, param7 = AMSL altitude, NaN = use
MIS_TAKEOFF_ALT), NAV_LAND (21), REQUEST_MESSAGE (512) for AUTOPILOT_VERSION, HOME_POSITION,
SYS_STATUS and EXTENDED_SYS_STATE, REQUEST_AUTOPILOT_CAPABILITIES (520) and
SET_MESSAGE_INTERVAL (511, accepted; the stream rates are fixed). Anything else: UNSUPPORTED.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator import mavlink_telemetry as tm
from simulator.modes import Px4Mode
from simulator.px4_modes import Px4ModeLogic, RateSetpoint, Result

_FORCE_MAGIC = 21196


def handle_command(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message, logic: Px4ModeLogic,
                   now_s: float, *, sysid: int, home: tm.Home,
                   battery: tm.Battery) -> tuple[Result, mavlink.MAVLink_message | None]:
    """(result for the ACK, message to send after the ACK or None)."""
    cmd = msg.command
    p = [msg.param1, msg.param2, msg.param3, msg.param4]
    if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        return logic.request_arm(p[0] > 0.5, now_s, force=_int(p[1]) == _FORCE_MAGIC), None
    if cmd == mavlink.MAV_CMD_DO_SET_MODE:
        mode = Px4Mode.from_main_sub(_int(p[1]), _int(p[2])) if _int(p[0]) & 1 else None
        return (Result.UNSUPPORTED if mode is None else logic.request_mode(mode, now_s)), None
    if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
        alt = float(msg.param7) if msg.get_type() == "COMMAND_LONG" else float(msg.z)
        height = alt - home.alt_m if math.isfinite(alt) else None
        return logic.request_takeoff(height, now_s), None
    if cmd == mavlink.MAV_CMD_NAV_LAND:
        return logic.request_mode(Px4Mode.LAND, now_s), None
    if cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
        wanted = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                  if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else _int(p[0]))
        reply = requested_message(mav, wanted, logic, sysid=sysid, home=home, battery=battery)
        return (Result.UNSUPPORTED if reply is None else Result.ACCEPTED), reply
    if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        return Result.ACCEPTED, None
    return Result.UNSUPPORTED, None


def rate_setpoint(msg: mavlink.MAVLink_message, now_s: float) -> RateSetpoint | None:
    """SET_ATTITUDE_TARGET with ATTITUDE_IGNORE (128) and rates + thrust used, else None."""
    mask = msg.type_mask
    if not mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE or mask & 0x47:
        return None  # only body rates + thrust are supported (the way the agent flies)
    rates_frd = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], float)
    if not (np.all(np.isfinite(rates_frd)) and math.isfinite(msg.thrust)):
        return None
    return RateSetpoint(rates_frd, min(max(float(msg.thrust), 0.0), 1.0), now_s,
                        int(msg.time_boot_ms))


def requested_message(mav: mavlink.MAVLink, msg_id: int, logic: Px4ModeLogic, *, sysid: int,
                      home: tm.Home, battery: tm.Battery) -> mavlink.MAVLink_message | None:
    if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return tm.autopilot_version(mav, sysid)
    if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
        return tm.home_position(mav, home)
    if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
        return tm.status_messages(mav, battery, logic.landed_state)[0]
    if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return tm.status_messages(mav, battery, logic.landed_state)[1]
    return None


def _int(value: float) -> int:
    """A MAVLink float parameter as an int (NaN, 'not set', is 0)."""
    return int(value) if math.isfinite(value) else 0

"""The CiA 402 (IEC 61800-7-201) objects the servo link uses, by index, and the drive state machine.

CiA 402 fixes the index of every object, not its name: each vendor's EDS names them its own
way ("Position actual value", "Position Actual Value 1", ...). The servo link and the simulated
drives address everything by the indices of the objects below. Required objects stop bring-up
when a drive's EDS lacks them; optional ones are written when present and skipped (logged) when
not (app/arm/servo_link.py says which are which).

Units (the drive's, converted at the edge in app/arm/units.py): positions in encoder counts,
velocities in counts per second (0x606C, as 0x60A9 "SI unit velocity" = inc/s on the drives
here), the maximum motor speed 0x6080 in motor revolutions per minute, decelerations in counts
per second squared.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Obj:
    """One object of a drive's dictionary."""

    index: int
    subindex: int
    name: str  # ours, for messages: the EDS's own name may differ

    def __str__(self) -> str:
        sub = f"sub{self.subindex}" if self.subindex else ""
        return f"0x{self.index:04X}{sub} ({self.name})"


# CiA 301 communication objects
DEVICE_TYPE = Obj(0x1000, 0, "device type")
ERROR_HISTORY = Obj(0x1003, 0, "pre-defined error field")  # sub 0: how many; sub 1...: the errors, newest first
CONSUMER_HEARTBEAT = Obj(0x1016, 1, "consumer heartbeat time")  # [(node id << 16) | ms]
PRODUCER_HEARTBEAT = Obj(0x1017, 0, "producer heartbeat time")  # [ms]
VENDOR_ID = Obj(0x1018, 1, "vendor id")
PRODUCT_CODE = Obj(0x1018, 2, "product code")
REVISION = Obj(0x1018, 3, "revision number")
SERIAL = Obj(0x1018, 4, "serial number")
# CiA 402 drive objects
ERROR_CODE = Obj(0x603F, 0, "error code")
CONTROLWORD = Obj(0x6040, 0, "controlword")
STATUSWORD = Obj(0x6041, 0, "statusword")
QUICK_STOP_OPTION = Obj(0x605A, 0, "quick stop option code")
MODES_OF_OPERATION = Obj(0x6060, 0, "modes of operation")
MODES_DISPLAY = Obj(0x6061, 0, "modes of operation display")
POSITION_ACTUAL = Obj(0x6064, 0, "position actual value")  # [counts]
VELOCITY_ACTUAL = Obj(0x606C, 0, "velocity actual value")  # [counts/s], or motor rpm (can.velocity_unit)
TARGET_POSITION = Obj(0x607A, 0, "target position")  # [counts]
POSITION_LIMIT_MIN = Obj(0x607D, 1, "min software position limit")  # [counts]
POSITION_LIMIT_MAX = Obj(0x607D, 2, "max software position limit")  # [counts]
MAX_MOTOR_SPEED = Obj(0x6080, 0, "max motor speed")  # [rpm]
QUICK_STOP_DECELERATION = Obj(0x6085, 0, "quick stop deceleration")  # [counts/s^2]
INTERPOLATION_PERIOD_VALUE = Obj(0x60C2, 1, "interpolation time period value")  # [10^index s]
INTERPOLATION_PERIOD_INDEX = Obj(0x60C2, 2, "interpolation time index")
SUPPORTED_DRIVE_MODES = Obj(0x6502, 0, "supported drive modes")

DRIVE_PROFILE = 402  # device type 0x1000, low 16 bits: the device profile number
CSP_MODE = 8  # cyclic synchronous position (0x6060 / 0x6061)
CSP_SUPPORTED_BIT = 1 << 7  # 0x6502 bit 7: csp supported
EMCY_HEARTBEAT = 0x8130  # CiA 301 emergency code: life guard or heartbeat error

# Controlwords (CiA 402 Table 33): the commands of the state machine, by transition
SHUTDOWN = 0x0006  # 2, 6, 8
SWITCH_ON = 0x0007  # 3
ENABLE_OPERATION = 0x000F  # 4, 16
DISABLE_VOLTAGE = 0x0000  # 7, 9, 10, 12
QUICK_STOP = 0x0002  # 11 (and 7, 10 from the lower states)
FAULT_RESET = 0x0080  # 15 (rising edge of bit 7)

# Statusword (CiA 402 Table 30): (mask, value) -> state
STATUSWORD_STATES = (
    (0x4F, 0x00, "NOT READY TO SWITCH ON"),
    (0x4F, 0x40, "SWITCH ON DISABLED"),
    (0x6F, 0x21, "READY TO SWITCH ON"),
    (0x6F, 0x23, "SWITCHED ON"),
    (0x6F, 0x27, "OPERATION ENABLED"),
    (0x6F, 0x07, "QUICK STOP ACTIVE"),
    (0x4F, 0x0F, "FAULT REACTION ACTIVE"),
    (0x4F, 0x08, "FAULT"),
)
# the statusword a drive in each state reports (bit 4 voltage enabled, bit 5 quick stop off)
STATUSWORD_OF = {
    "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0031,
    "SWITCHED ON": 0x0033,
    "OPERATION ENABLED": 0x0037,
    "QUICK STOP ACTIVE": 0x0017,
    "FAULT REACTION ACTIVE": 0x001F,
    "FAULT": 0x0018,
}


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports."""
    for mask, value, state in STATUSWORD_STATES:
        if statusword & mask == value:
            return state
    return "UNKNOWN"


def is_fault(statusword: int) -> bool:
    """Bit 3: fault (FAULT or FAULT REACTION ACTIVE)."""
    return bool(statusword & 0x0008)


def command_of(controlword: int) -> str:
    """The state machine command a controlword carries (CiA 402 Table 33: bits 0-3 and 7)."""
    if controlword & 0x80:
        return "fault_reset"
    if not controlword & 0x02:
        return "disable_voltage"
    if not controlword & 0x04:
        return "quick_stop"
    return {0x06: "shutdown", 0x07: "switch_on", 0x0F: "enable"}.get(controlword & 0x0F, "none")


# The drive's state machine as data: (state, command) -> next state, with the standard's
# transition numbers (CiA 402 Figure 10).
TRANSITIONS = {
    ("SWITCH ON DISABLED", "shutdown"): "READY TO SWITCH ON",  # 2
    ("READY TO SWITCH ON", "switch_on"): "SWITCHED ON",  # 3
    ("READY TO SWITCH ON", "enable"): "OPERATION ENABLED",  # 3 + 4
    ("SWITCHED ON", "enable"): "OPERATION ENABLED",  # 4
    ("OPERATION ENABLED", "switch_on"): "SWITCHED ON",  # 5
    ("SWITCHED ON", "shutdown"): "READY TO SWITCH ON",  # 6
    ("READY TO SWITCH ON", "disable_voltage"): "SWITCH ON DISABLED",  # 7
    ("READY TO SWITCH ON", "quick_stop"): "SWITCH ON DISABLED",  # 7
    ("OPERATION ENABLED", "shutdown"): "READY TO SWITCH ON",  # 8
    ("OPERATION ENABLED", "disable_voltage"): "SWITCH ON DISABLED",  # 9
    ("SWITCHED ON", "disable_voltage"): "SWITCH ON DISABLED",  # 10
    ("SWITCHED ON", "quick_stop"): "SWITCH ON DISABLED",  # 10
    ("OPERATION ENABLED", "quick_stop"): "QUICK STOP ACTIVE",  # 11
    ("QUICK STOP ACTIVE", "disable_voltage"): "SWITCH ON DISABLED",  # 12
    ("FAULT", "fault_reset"): "SWITCH ON DISABLED",  # 15
    ("QUICK STOP ACTIVE", "enable"): "OPERATION ENABLED",  # 16
}

# What the master sends, state by state, to bring a drive to OPERATION ENABLED
ENABLE_STEP = {
    "FAULT": FAULT_RESET,
    "SWITCH ON DISABLED": SHUTDOWN,
    "READY TO SWITCH ON": SWITCH_ON,
    "SWITCHED ON": ENABLE_OPERATION,
    "QUICK STOP ACTIVE": DISABLE_VOLTAGE,  # 12, then up again from SWITCH ON DISABLED (16 is optional)
    "OPERATION ENABLED": ENABLE_OPERATION,
}

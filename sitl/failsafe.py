"""The vehicle's own failsafes besides offboard loss: ground-station (datalink) loss and low battery.

Pure: :func:`check` maps (state, inputs, seconds since a ground station was last heard) to a new state
and the STATUSTEXTs to send; the vehicle passes the time in (it notes heartbeats with :func:`heard`, the
only IO here) and reads no clock. Offboard loss stays in :func:`sitl.model.step` (COM_OF_LOSS_T), the
position failsafe in :mod:`sitl.aero`. Each personality reads its own parameters:

* PX4 (v1.14): NAV_DLL_ACT after COM_DL_LOSS_T s without a HEARTBEAT of type GCS (ignored in Land, as
  PX4 does); battery state of charge below BAT_LOW_THR warns, below BAT_CRIT_THR / BAT_EMERGEN_THR acts
  by COM_LOW_BAT_ACT (0 warn, 1 Return, 2 Land, 3 Return at critical and Land at emergency).
* ArduCopter (4.5): FS_GCS_ENABLE after FS_GCS_TIMEOUT s without a HEARTBEAT from SYSID_MYGCS (255);
  low / critical battery when the pack voltage is under BATT_LOW_VOLT / BATT_CRIT_VOLT or the remaining
  capacity under BATT_LOW_MAH / BATT_CRIT_MAH (0 turns each off), acting by BATT_FS_LOW_ACT / _CRT_ACT.
  SmartRTL and DO_LAND_START are not simulated (→ RTL, or Land where ArduPilot's fallback is Land); Brake
  is Hold.

An action fires once, when its condition starts (a battery level only gets worse, so each level once;
the GCS loss again after a HEARTBEAT was heard), and only armed in the air. It never trades a landing for
a return or a hold, nor a return for a hold. Terminate and Disarm stop the motors: the vehicle falls.
"""

from __future__ import annotations

import enum
from dataclasses import replace
from typing import Optional

from . import model
from .state import FailsafeParams, Mode, StepInputs, VehicleState

__all__ = ["Action", "Battery", "FailsafeParams", "active", "announce", "battery_level", "check", "heard",
           "MAV_TYPE_GCS", "ARDUPILOT_GCS_SYSID"]

MAV_TYPE_GCS = 6
ARDUPILOT_GCS_SYSID = 255  # SYSID_MYGCS default
SEV_CRITICAL, SEV_WARNING, SEV_INFO = 2, 4, 6


class Action(enum.Enum):
    NONE = "none"
    WARN = "warn"
    HOLD = "hold"
    RTL = "rtl"
    LAND = "land"
    TERMINATE = "terminate"
    DISARM = "disarm"


class Battery(enum.IntEnum):
    OK = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


A = Action
_PX4_DLL = {0: A.NONE, 1: A.HOLD, 2: A.RTL, 3: A.LAND, 5: A.TERMINATE, 6: A.DISARM}
_AP_GCS = {0: A.NONE, 1: A.RTL, 2: A.RTL, 3: A.RTL, 4: A.LAND, 5: A.LAND, 6: A.RTL, 7: A.HOLD}
_AP_BATT = {0: A.WARN, 1: A.LAND, 2: A.RTL, 3: A.RTL, 4: A.LAND, 5: A.TERMINATE, 6: A.RTL, 7: A.HOLD}
_PX4_BATT = {  # COM_LOW_BAT_ACT → (action at critical, at emergency); low only warns
    0: (A.WARN, A.WARN), 1: (A.RTL, A.RTL), 2: (A.LAND, A.LAND), 3: (A.RTL, A.LAND)}
_MODE = {A.HOLD: Mode.HOLD, A.RTL: Mode.RTL, A.LAND: Mode.LAND}
_RANK = {Mode.LAND: 3, Mode.RTL: 2}  # a failsafe never steps down this ladder (anything else ranks 0, Hold 1)
_WORDS = {Battery.LOW: "low", Battery.CRITICAL: "critical", Battery.EMERGENCY: "emergency"}


def battery_level(state: VehicleState, inputs: StepInputs) -> Battery:
    """The battery warning level the personality's thresholds give for ``state``."""
    f, p = inputs.failsafe, inputs.params
    if not inputs.ardupilot:
        left = 1.0 - state.energy_used_j / max(p.battery_energy_j, 1.0)
        return (Battery.EMERGENCY if left < f.bat_emergency else Battery.CRITICAL if left < f.bat_crit
                else Battery.LOW if left < f.bat_low else Battery.OK)
    volt = model.pack_voltage_v(state, p)
    left_mah = p.battery_capacity_mah - state.charge_used_c / 3.6
    if (f.crit_volt_v > 0.0 and volt < f.crit_volt_v) or (f.crit_mah > 0.0 and left_mah < f.crit_mah):
        return Battery.CRITICAL
    if (f.low_volt_v > 0.0 and volt < f.low_volt_v) or (f.low_mah > 0.0 and left_mah < f.low_mah):
        return Battery.LOW
    return Battery.OK


def _battery_action(level: Battery, inputs: StepInputs) -> Action:
    f = inputs.failsafe
    if inputs.ardupilot:
        return _AP_BATT.get(f.low_action if level is Battery.LOW else f.crit_action, A.WARN)
    if level is Battery.LOW:
        return A.WARN
    critical, emergency = _PX4_BATT.get(f.low_bat_action, (A.WARN, A.WARN))
    return critical if level is Battery.CRITICAL else emergency


def _gcs_loss(state: VehicleState, inputs: StepInputs) -> tuple[Action, float]:
    """(action, timeout s) of the personality's GCS failsafe."""
    f = inputs.failsafe
    if not inputs.ardupilot:
        return _PX4_DLL.get(f.dll_action, A.NONE), f.dl_loss_s
    if f.gcs_enable == 2 and state.mode is Mode.MISSION:  # "continue with the mission in AUTO"
        return A.NONE, f.gcs_timeout_s
    return _AP_GCS.get(f.gcs_enable, A.NONE), f.gcs_timeout_s


def gcs_loss_acts_px4(inputs: StepInputs) -> bool:
    """PX4: whether a GCS loss does anything (NAV_DLL_ACT not Disabled; ``check`` then marks the datalink lost)."""
    return _PX4_DLL.get(inputs.failsafe.dll_action, A.NONE) is not A.NONE


def _apply(state: VehicleState, inputs: StepInputs, action: Action) -> VehicleState:
    """Carry out a mode or motor action (armed, in the air); the failsafe counters mark it."""
    if action in (A.TERMINATE, A.DISARM):
        new, _ = model.disarm(state, force=True)
    else:
        mode = _MODE[action]
        if _RANK.get(state.mode, 1 if state.mode is Mode.HOLD else 0) >= _RANK.get(mode, 1):
            return state  # already landing (or returning, for a hold): keep at it
        new, _ = model.set_mode(state, inputs, mode)
    return replace(new, failsafe_count=state.failsafe_count + 1, failsafe_at_s=state.t_s)


def _outcome(state: VehicleState) -> str:
    return "motors off" if not state.armed else state.mode.value


def check(state: VehicleState, inputs: StepInputs, gcs_silence_s: Optional[float]
          ) -> tuple[VehicleState, list[tuple[int, str]]]:
    """Run the GCS-loss and battery failsafes once; ``gcs_silence_s``: seconds since a ground station's
    HEARTBEAT (None: none heard yet, which never counts as a loss). Returns the state and the
    (severity, text) STATUSTEXTs to send."""
    notes: list[tuple[int, str]] = []
    flying = state.armed and not state.landed
    action, timeout_s = _gcs_loss(state, inputs)
    lost = gcs_silence_s is not None and gcs_silence_s > timeout_s
    if lost and not state.datalink_lost and action is not A.NONE:
        state = replace(state, datalink_lost=True)
        if flying and not (state.mode is Mode.LAND and not inputs.ardupilot):
            state = _apply(state, inputs, action)
        notes.append((SEV_CRITICAL, f"Failsafe: GCS connection lost, {_outcome(state)}"))
    elif state.datalink_lost and not lost:
        state = replace(state, datalink_lost=False)
        notes.append((SEV_INFO, "GCS connection regained"))
    level = battery_level(state, inputs)
    if level > state.battery_level:
        state = replace(state, battery_level=int(level))
        action = _battery_action(level, inputs)
        if flying and action not in (A.NONE, A.WARN):
            state = _apply(state, inputs, action)
            notes.append((SEV_CRITICAL, f"Failsafe: battery {_WORDS[level]}, {_outcome(state)}"))
        else:
            notes.append((SEV_WARNING if level is Battery.LOW else SEV_CRITICAL, f"Battery {_WORDS[level]}"))
    return state, notes


def announce(checked: VehicleState, after: VehicleState, notes: list[tuple[int, str]]) -> list[tuple[int, str]]:
    """All STATUSTEXTs of one vehicle step: :func:`check`'s ``notes``, then what ``model.step`` did by itself
    between ``checked`` and ``after`` (position or offboard failsafe, disarm by landing, takeoff done)."""
    out = list(notes)
    if after.position_failsafe and not checked.position_failsafe:
        out.append((SEV_WARNING, "Failsafe: no position estimate, land"))
    elif after.failsafe_count != checked.failsafe_count:
        out.append((SEV_WARNING, f"Failsafe: offboard signal lost, {'disarmed' if not after.armed else after.mode.value}"))
    elif checked.armed and not after.armed:
        out.append((SEV_INFO, "Disarmed by landing"))
    elif after.mode is not checked.mode and checked.mode is Mode.TAKEOFF:
        out.append((SEV_INFO, "Takeoff complete"))
    return out


def active(state: VehicleState) -> bool:
    """A failsafe put the vehicle in its mode and nobody changed it since (HEARTBEAT: MAV_STATE_CRITICAL)."""
    return state.armed and state.failsafe_at_s is not None and state.mode_since_s == state.failsafe_at_s


def heard(vehicle, link, msg) -> None:
    """HEARTBEAT handler: note when a ground station spoke (PX4: any HEARTBEAT of type GCS; ArduPilot: one
    from SYSID_MYGCS), in the vehicle's sim time, for :func:`check`."""
    if vehicle.inputs.ardupilot:
        if msg.get_srcSystem() != ARDUPILOT_GCS_SYSID:
            return
    elif msg.type != MAV_TYPE_GCS:
        return
    vehicle.gcs_heard_s = vehicle.state.t_s

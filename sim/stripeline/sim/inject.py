"""Faults injected into a running emulated station (tests, demos): a loaded belt, a noisy serial line, a jam."""

from __future__ import annotations

from .hil import EmulatedMcu

_NORMAL = "_inject_normal"   # the scenario's own values, kept on the MCU the first time one is changed


def _normal(mcu: EmulatedMcu) -> dict:
    if not hasattr(mcu, _NORMAL):
        sc = mcu.scenario
        setattr(mcu, _NORMAL, {"speed_max_mm_s": sc.speed_max_mm_s, "line_noise": sc.line_noise})
    return getattr(mcu, _NORMAL)


def belt_load(mcu: EmulatedMcu, factor: float) -> None:
    """The belt runs at `factor` of its normal speed for the same duty (a load or a slipping drive); 1.0 ends it.
    The plant reads its scenario on every step, so the change takes hold at once (the motor's lag aside)."""
    if not 0.0 < factor <= 10.0:
        raise ValueError(f"belt_load factor must be in (0, 10], got {factor!r}")
    mcu.scenario.speed_max_mm_s = _normal(mcu)["speed_max_mm_s"] * factor


def serial_noise(mcu: EmulatedMcu, probability: float) -> None:
    """Corrupt each UART byte (both directions) with this probability; 0 ends it."""
    if not 0.0 <= probability <= 0.5:
        raise ValueError(f"serial_noise probability must be in [0, 0.5], got {probability!r}")
    _normal(mcu)
    mcu.scenario.line_noise = probability


def clear(mcu: EmulatedMcu) -> None:
    """Every injected fault ended: the scenario's own belt speed and line noise again."""
    normal = _normal(mcu)
    mcu.scenario.speed_max_mm_s = normal["speed_max_mm_s"]
    mcu.scenario.line_noise = normal["line_noise"]


def jam(mcu: EmulatedMcu, seconds: float) -> None:
    """The belt stops dead now for `seconds` (plant time), motor or not: the firmware latches its jam fault
    and stops the motor. The jam then ends by itself; the fault stays latched until cleared (cmd/start)."""
    if not 0.0 < seconds <= 3600.0:
        raise ValueError(f"jam seconds must be in (0, 3600], got {seconds!r}")
    mcu.scenario.jam_for_s = seconds
    mcu.scenario.jam_at_s = mcu.t

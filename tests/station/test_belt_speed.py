"""The belt speed the station reports: from the MCU's own clock when it sends timed counts, never a slope across two clocks."""

import time

import pytest

from stripeline.edge.daemon.health import Belt

MM_PER_COUNT = 0.19


def test_speed_follows_the_mcu_clock_when_the_host_clock_runs_at_another_rate():
    # An emulated MCU behind real time: 10 ms of MCU time pass in each host step, the belt makes 50 counts
    # per MCU 10 ms (5000 counts/s = 950 mm/s at 0.19 mm/count); trigger reports arrive on the host's clock too.
    belt = Belt(MM_PER_COUNT)
    host0 = time.monotonic()
    for i in range(40):
        count = 1000 + 50 * i
        belt.note_mcu(i * 0.010, count)                   # status telemetry: the MCU's timestamp
        belt.note(host0 + i * 0.037, count + 3)           # a trigger report: the host's (slower) arrival clock
    assert belt.speed_mm_s == pytest.approx(5000 * MM_PER_COUNT, rel=1e-6)
    assert belt.encoder == 1000 + 50 * 39 + 3


def test_without_mcu_timed_counts_the_host_clock_gives_the_speed():
    belt = Belt(MM_PER_COUNT)
    host0 = time.monotonic() - 0.5
    for i in range(20):
        belt.note(host0 + i * 0.02, 200 + 10 * i)
    assert belt.speed_mm_s == pytest.approx(500 * MM_PER_COUNT, rel=1e-6)


def test_an_mcu_restart_starts_a_new_slope_instead_of_a_negative_one():
    belt = Belt(MM_PER_COUNT)
    for i in range(10):
        belt.note_mcu(100.0 + i * 0.01, 9000 + 20 * i)
    for i in range(5):                                   # the MCU restarted: its clock and counts begin again
        belt.note_mcu(i * 0.01, 20 * i)
    assert belt.speed_mm_s == pytest.approx(2000 * MM_PER_COUNT, rel=1e-6)


def test_a_silent_mcu_reads_zero_not_the_last_speed(monkeypatch):
    belt = Belt(MM_PER_COUNT)
    for i in range(10):
        belt.note_mcu(i * 0.01, 20 * i)
    assert belt.speed_mm_s > 0
    later = time.monotonic() + Belt.STALE_S + 0.5
    monkeypatch.setattr(time, "monotonic", lambda: later)
    assert belt.speed_mm_s == 0.0

"""The MCU's latched-fault byte decoded by name (proto.uart.constants.fault_names), against the header's codes."""

import re
from pathlib import Path

import pytest

from stripeline.proto.uart.constants import FAULT_HEARTBEAT, FAULT_JAM, fault_names

HEADER = Path(__file__).resolve().parents[2] / "proto" / "stripeline_proto.h"


def test_each_latched_bit_is_named_lowest_code_first():
    assert fault_names(0) == []
    assert fault_names(1 << (FAULT_HEARTBEAT - 1)) == ["heartbeat lost"]
    assert fault_names(1 << (FAULT_JAM - 1)) == ["jam"]
    assert fault_names(0x03) == ["heartbeat lost", "jam"]


def test_a_bit_no_code_names_is_shown_not_dropped():
    assert fault_names(0x81) == ["heartbeat lost", "unknown fault code 8"]


def test_every_fault_code_of_the_firmware_header_has_a_name():
    codes = {int(v) for v in re.findall(r"#define FAULT_\w+ (\d+)", HEADER.read_text())}
    assert codes == {FAULT_HEARTBEAT, FAULT_JAM}
    for code in codes:
        assert not fault_names(1 << (code - 1))[0].startswith("unknown")


@pytest.mark.parametrize("bad", [-1, 256, 1.0, True, "1", None])
def test_anything_but_the_status_byte_is_refused(bad):
    with pytest.raises(ValueError, match="0..255"):
        fault_names(bad)


def test_mcu_status_prints_the_faults_by_name(capsys):
    from types import SimpleNamespace

    from stripeline.edge.link.cli import _print_status

    st = SimpleNamespace(uptime_ms=1, count=2, speed_cps=3.0, motor_on=False, duty_now=0, duty_target=0,
                         gate_a_clear=True, gate_b_clear=True, faults=0x02, trigger_n=4, trigger_k=0,
                         rejects_pending=0, rejects_fired=0, crc_errors=0, framing_errors=0, overruns=0,
                         dropped_events=0)
    _print_status(st)
    assert "faults jam (0x02)" in capsys.readouterr().out
    _print_status(SimpleNamespace(**{**vars(st), "faults": 0}))
    assert "faults none (0x00)" in capsys.readouterr().out

"""Alarms: the health rules raise and clear with their times and a plain sentence (unit, on made-up status
samples and a test clock), and over a running station (faults injected into the plant, stripeline.sim.inject):
a loaded belt raises `belt_speed` on Zenoh `alarm` and in status and ending the load clears it; a jam raises
the MCU's fault by name and starting the belt clears it; a noisy serial line raises `serial_errors`."""

import json
import shutil
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import wait_for  # noqa: E402

from stripeline.edge.daemon.alarms import AlarmLimits, StationAlarms  # noqa: E402
from stripeline.proto.payloads import PayloadError, parse_alarm, parse_status  # noqa: E402


class Clock:
    def __init__(self, t=1_800_000_000.0):
        self.t = t

    def __call__(self):
        return self.t


def status(speed=45.0, motor_on=True, serial=0, dropped=0, parts=0, latency=0.0, latched=0, silent=False):
    return {"belt_speed_mm_s": speed,
            "counters": {"serial_errors": serial, "dropped_capture": dropped, "dropped_processing": 0,
                         "parts": parts, "last_latency_ms": latency},
            "mcu": {"motor_on": motor_on, "faults_latched": latched, "silent": silent}}


def rig(**limits):
    clock, sent = Clock(), []
    alarms = StationAlarms(AlarmLimits(**limits), publish=sent.append, clock=clock)
    return alarms, clock, sent


def run(alarms, clock, sample, seconds, step=0.5):
    out = None
    for _ in range(int(seconds / step)):
        clock.t += step
        out = alarms.watch(sample)
    return out


def test_belt_speed_off_its_set_point_raises_after_the_hold_and_clears_after_it():
    alarms, clock, sent = rig(belt_speed_mm_s=45.0, speed_tolerance=0.2, speed_hold_s=3.0)
    assert run(alarms, clock, status(speed=44.0), 5)["alarms"] == []
    t_slow = clock.t
    out = run(alarms, clock, status(speed=15.0), 2.5)
    assert out["alarms"] == [] and sent == []              # not yet: 2.5 s < the 3 s hold
    out = run(alarms, clock, status(speed=15.0), 1.5)
    assert [a["id"] for a in out["alarms"]] == ["belt_speed"]
    (raised,) = sent
    assert raised["state"] == "raised" and raised["cleared"] is None and raised["seq"] == 1
    assert t_slow + 3.0 <= raised["raised"] <= t_slow + 3.6
    assert "15.0 mm/s" in raised["text"] and "67% below" in raised["text"] and "45 mm/s" in raised["text"]
    t_back = clock.t
    run(alarms, clock, status(speed=46.0), 2.5)
    assert len(sent) == 1                                   # back, but not for the hold yet
    out = run(alarms, clock, status(speed=46.0), 1.0)
    assert out["alarms"] == [] and len(sent) == 2
    cleared = sent[1]
    assert cleared["state"] == "cleared" and cleared["raised"] == raised["raised"]
    assert t_back + 3.0 <= cleared["cleared"] <= t_back + 3.6 and cleared["seq"] == 2
    assert [c["state"] for c in out["alarm_log"]] == ["raised", "cleared"]


def test_a_stopped_belt_or_no_set_point_is_not_off_speed():
    alarms, clock, sent = rig(belt_speed_mm_s=45.0, speed_hold_s=1.0)
    run(alarms, clock, status(speed=0.0, motor_on=False), 5)
    assert sent == []
    alarms, clock, sent = rig()                             # belt_speed_mm_s 0: the rule is off
    run(alarms, clock, status(speed=3.0), 10)
    assert sent == []


def test_serial_errors_over_the_threshold_within_the_window():
    alarms, clock, sent = rig(serial_errors=10, serial_window_s=10.0)
    errors = 0
    for _ in range(40):                                     # 0.8 a second: 8 in any 10 s, under 10
        clock.t += 1.0
        errors += 0.8
        alarms.watch(status(serial=int(errors)))
    assert sent == []
    for _ in range(10):                                     # 3 a second: over 10 within 10 s
        clock.t += 1.0
        errors += 3
        out = alarms.watch(status(serial=int(errors)))
    assert [a["id"] for a in out["alarms"]] == ["serial_errors"]
    assert "serial line errors in the last 10 s" in out["alarms"][0]["text"]
    for _ in range(12):                                     # quiet again for a whole window: cleared
        clock.t += 1.0
        out = alarms.watch(status(serial=int(errors)))
    assert out["alarms"] == [] and [c["state"] for c in sent] == ["raised", "cleared"]


def test_mcu_faults_by_name_and_a_silent_mcu():
    alarms, clock, sent = rig()
    out = run(alarms, clock, status(latched=0b11), 1)
    ids = sorted(a["id"] for a in out["alarms"])
    assert ids == ["mcu_fault:heartbeat lost", "mcu_fault:jam"]
    jam = next(a for a in out["alarms"] if a["id"] == "mcu_fault:jam")
    assert "jam" in jam["text"] and jam["severity"] == "fault" and "0x" not in jam["text"]
    out = run(alarms, clock, status(latched=0b10), 1)
    assert [a["id"] for a in out["alarms"]] == ["mcu_fault:jam"]
    out = run(alarms, clock, status(latched=0b10000000), 1)
    assert [a["id"] for a in out["alarms"]] == ["mcu_fault:unknown fault code 8"]
    out = run(alarms, clock, status(silent=True, latched=0b10), 1)   # silent: its old latch is not news
    assert [a["id"] for a in out["alarms"]] == ["mcu_silent"]


def test_dropped_frames_and_latency_over_budget():
    alarms, clock, sent = rig(dropped_frames=5, dropped_window_s=10.0, latency_budget_ms=200.0)
    out = run(alarms, clock, status(dropped=4, parts=1, latency=150.0), 2)
    assert out["alarms"] == []                              # 4 dropped (from 0 at the first sample) < 5
    out = run(alarms, clock, status(dropped=9, parts=2, latency=900.0), 1)
    assert sorted(a["id"] for a in out["alarms"]) == ["dropped_frames", "latency"]
    assert "900 ms" in next(a for a in out["alarms"] if a["id"] == "latency")["text"]
    out = run(alarms, clock, status(dropped=9, parts=3, latency=120.0), 11)
    assert out["alarms"] == []


def test_each_change_is_a_valid_alarm_message_and_a_bad_one_is_refused():
    alarms, clock, sent = rig(belt_speed_mm_s=45.0, speed_hold_s=0.0)
    run(alarms, clock, status(speed=10.0), 1)
    run(alarms, clock, status(speed=45.0), 1)
    for change in sent:
        msg = json.dumps({"station": "line1", **change})
        assert parse_alarm(msg, "line1")["id"] == "belt_speed"
    good = {"station": "line1", **sent[1]}
    for field, bad in (("state", "gone"), ("cleared", None), ("raised", float("nan")), ("seq", 0), ("text", 3)):
        with pytest.raises(PayloadError) as err:
            parse_alarm(json.dumps({**good, field: bad}))
        assert field in str(err.value)
    with pytest.raises(PayloadError, match="station"):
        parse_alarm(json.dumps(good), "line2")


NEEDS_S51 = pytest.mark.skipif(shutil.which("s51") is None, reason="s51 not installed (make setup installs sdcc-ucsim)")


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    """One demo station for the station tests below, with a host listening on `alarm` and `status`."""
    from stripeline.proto.keys import StationKeys
    from stripeline.proto.session import close_session, open_session
    from stripeline.sim.demo import DemoGeometry, DemoRun, DemoScene

    scene = DemoScene(n_parts=40, seed=3, geometry=DemoGeometry(speed_mm_s=45.0))
    port = 17481
    keys = StationKeys("demo1")
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    got, statuses = [], []
    subs = [host.declare_subscriber(keys.alarm, lambda s: got.append(parse_alarm(s.payload.to_bytes(), "demo1"))),
            host.declare_subscriber(keys.status, lambda s: statuses.append(parse_status(s.payload.to_bytes())))]
    try:
        with DemoRun(scene, tmp_path_factory.mktemp("alarms"), realtime=True,
                     listen=[f"tcp/127.0.0.1:{port}"]) as demo:
            assert wait_for(lambda: len(statuses) > 2, timeout=30)
            yield scene, demo, got, statuses
            assert [a["seq"] for a in got] == list(range(1, len(got) + 1))    # one message per change, none lost
    finally:
        for s in subs:
            s.undeclare()
        close_session(host)


@pytest.mark.hil
@NEEDS_S51
def test_a_loaded_belt_raises_belt_speed_and_ending_the_load_clears_it(running):
    from stripeline.sim import inject

    scene, demo, got, statuses = running
    speed = lambda: statuses[-1]["belt_speed_mm_s"]
    # the station reads the belt's speed on the MCU's clock (health.Belt), so this holds on a loaded machine too,
    # where s51 runs behind real time
    assert wait_for(lambda: abs(speed() - scene.belt_speed_mm_s) < 5, timeout=30), f"speed {speed()}"
    n = len(statuses)
    assert wait_for(lambda: len(statuses) > n + 8, timeout=10)   # running at speed for a few samples more
    assert not [a for a in got if a["id"] == "belt_speed"], f"raised at speed: {got}"
    inject.belt_load(demo.mcu, 0.33)
    raised = wait_for(lambda: [a for a in got if a["id"] == "belt_speed" and a["state"] == "raised"], timeout=30)
    assert raised, (got, speed())                                   # (slower is never a reason not to raise)
    assert "below its set-point" in raised[0]["text"]
    assert wait_for(lambda: any(a["id"] == "belt_speed" for a in statuses[-1]["alarms"]), timeout=5)
    inject.belt_load(demo.mcu, 1.0)
    cleared = wait_for(lambda: [a for a in got if a["id"] == "belt_speed" and a["state"] == "cleared"], timeout=30)
    assert cleared, f"not cleared at speed {speed()}: {got}"
    assert cleared[0]["raised"] == raised[0]["raised"] < cleared[0]["cleared"]
    assert wait_for(lambda: not any(a["id"] == "belt_speed" for a in statuses[-1]["alarms"]), timeout=5)


@pytest.mark.hil
@NEEDS_S51
def test_a_jam_and_a_noisy_line_raise_their_alarms_on_a_running_station(running):
    from stripeline.sim import inject

    scene, demo, got, statuses = running
    # a jam: the MCU's fault by name, raised; cleared once the belt is started again (cmd/start)
    inject.jam(demo.mcu, 1.5)
    jam = wait_for(lambda: [a for a in got if a["id"] == "mcu_fault:jam" and a["state"] == "raised"], timeout=30)
    assert jam and "jam" in jam[0]["text"] and "0x" not in jam[0]["text"], got
    assert wait_for(lambda: any(a["id"] == "mcu_fault:jam" for a in statuses[-1]["alarms"]), timeout=5)
    assert wait_for(lambda: demo.mcu.t > demo.mcu.scenario.jam_at_s + 2.0, timeout=60)
    demo.station.daemon.controls.commands()["start"]({})
    assert wait_for(lambda: [a for a in got if a["id"] == "mcu_fault:jam" and a["state"] == "cleared"],
                    timeout=30), got
    # a noisy serial line: serial_errors (its clearing takes the 60 s window: the unit test has it)
    inject.serial_noise(demo.mcu, 0.01)
    noisy = wait_for(lambda: [a for a in got if a["id"] == "serial_errors" and a["state"] == "raised"], timeout=60)
    inject.clear(demo.mcu)
    assert noisy and "serial line errors in the last 60 s" in noisy[0]["text"], statuses[-1]["counters"]


def test_zenoh_md_documents_every_alarm_field():
    from stripeline.proto import payloads
    doc = (Path(__file__).parents[2] / "proto" / "zenoh.md").read_text()
    assert "stripeline/<st>/alarm" in doc
    undocumented = [n for n in payloads.ALARM.names if f'"{n}"' not in doc and f"`{n}`" not in doc]
    assert not undocumented


def test_alarm_log_goes_out_on_a_change_or_every_30_s_and_windows_stay_bounded():
    alarms, clock, sent = rig(belt_speed_mm_s=45.0, speed_hold_s=0.0, serial_window_s=86_400.0)
    assert "alarm_log" in alarms.watch(status())                 # the first sample has it
    assert "alarm_log" not in run(alarms, clock, status(), 5)
    assert run(alarms, clock, status(speed=5.0), 1.0)["alarm_log"][-1]["state"] == "raised"
    assert "alarm_log" not in run(alarms, clock, status(speed=5.0), 1)
    later = []
    for _ in range(60):                                          # unchanged for 30 s: sent once more
        clock.t += 0.5
        later.append("alarm_log" in alarms.watch(status(speed=5.0)))
    assert later.count(True) == 1
    # a day's window at two samples a second keeps at most ~1000 samples, and still counts the day's rise
    for i in range(20_000):
        clock.t += 0.5
        alarms.watch(status(speed=5.0, serial=i // 1000))
    assert len(alarms._serial._points) <= alarms._serial.KEEP + 2
    assert [a["id"] for a in alarms.active()].count("serial_errors") == 1   # 19 errors in the window >= 10

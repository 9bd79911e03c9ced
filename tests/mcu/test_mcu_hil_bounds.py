"""The simulators' own records stay bounded over a long run (a soak): the newest `keep`, every pulse counted."""

import pytest

from stripeline.sim.plant import Part, Plant, Scenario


def test_plant_records_keep_the_newest_and_count_every_pulse():
    plant = Plant(Scenario(parts=[Part(30.0, 20.0, i) for i in range(3)], start_mm=10.0), keep=5)
    for i in range(40):
        plant.step(0.01, 1.0)
        plant.observe("trigger", plant.t)
        if i % 4 == 0:
            plant.observe("reject", plant.t)
    assert len(plant.triggers) == 5 and plant.pulses["trigger"] == 40
    assert len(plant.rejects) == 5 and plant.pulses["reject"] == 10
    assert plant.triggers[-1].t == pytest.approx(plant.t)      # the newest kept, the oldest let go
    assert [r.t for r in plant.triggers] == sorted(r.t for r in plant.triggers)


@pytest.mark.hil
def test_emulated_mcu_drive_log_and_trigger_index_survive_the_bound():
    from stripeline.proto import uart as P
    from stripeline.sim.hil import EmulatedMcu

    seconds = 0.6
    script = [(0.01, P.encode_command(P.CMD_SET_TRIGGER, 1, 20)), (0.02, P.encode_command(P.CMD_MOTOR, 2, True, 255))]
    script += [(0.05 + 0.1 * i, P.encode_command(P.CMD_HEARTBEAT, 0)) for i in range(6)]
    sc = Scenario(parts=[Part(30.0, 20.0, i) for i in range(3)], start_mm=10.0)
    indices = []
    with EmulatedMcu(sc, host_script=script, duration_s=seconds, keep=4,
                     on_trigger=lambda index, count, mm: indices.append(index)) as st:
        st.wait_until(seconds)
        assert len(st.drive_log) == 4 and st.drive_log[-1][0] > seconds - 0.05
        assert len(st.plant.triggers) == 4 < st.plant.pulses["trigger"]
        # the camera's trigger index goes on counting past the bound
        assert indices == list(range(1, st.plant.pulses["trigger"] + 1))
        assert st.snapshot()["triggers"] == st.plant.pulses["trigger"]

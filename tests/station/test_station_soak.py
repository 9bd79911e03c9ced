"""`make soak` in miniature (~40 s): the emulated station with every fault injected once; its JSON adds up."""

import json
import subprocess
from pathlib import Path

import pytest

from stripeline.sim.soak import PLAN, Soak

pytestmark = pytest.mark.hil


def test_a_short_soak_survives_every_injection_and_its_figures_add_up(tmp_path):
    subprocess.run(["make", "-s", "-C", str(Path(__file__).resolve().parents[2] / "mcu"), "wrap"], check=True,
                   stdout=subprocess.DEVNULL)             # the image starting near the u32 wraps
    report = Soak(40.0, seed=3, workdir=tmp_path).run()
    assert not report["not_injected"], report["not_injected"]
    json.dumps(report)                                       # plain JSON
    done = {i["what"] for i in report["injected"]} | {i["what"] for i in report["not_injected"]}
    assert {name for name, _, _ in PLAN} <= done
    assert report["daemon_lives"] == 2 and report["mcu_resets"] == 1
    assert all(life["parts"] > 0 for life in report["lives"]), report["lives"]
    # every record reaches the subscriber once, through the stall, the full disk and the restart
    assert report["parts_delivered"] == report["records"] > 0
    assert report["duplicates"] == 0
    assert 0 < report["parts_measured"] <= report["parts_passed"]
    # no part dropped (issue 12): each one that passed the laser is measured or published saying why not, once
    assert report["parts_lost"] == 0, report["lost"]
    assert report["parts_measured"] + report["parts_not_measured"] == report["parts_passed"]
    assert report["records_on_no_part"] == 0, report["on_no_part"]
    # one record per part, also for the part under the laser when the daemon is killed (its tail measured by the
    # next daemon, laser only, and not also published as not measured from the journal: test_soak_restart.py)
    assert report["parts_duplicated"] == 0, report["duplicated"]
    assert report["rejects_fired"] >= report["rejects_due"]
    # the silent MCU was raised and cleared; the start on a running MCU, the reset and the full disk raised
    assert report["faults_cleared"] >= 1 and report["faults_raised"] >= 4
    faults = [f for life in report["lives"] for f in life["faults"]]
    assert any("started on a running MCU" in f for f in faults)
    assert any("budget" in f for f in faults)
    assert report["peak_rss_mib"] > 0 and report["store_bytes"] > 0

"""When a part is ready: its end decided from the height map as it grows (daemon/outlines.py), one clear
profile past its tail, with the entry gate as a cross-check. Orders of events (in encoder counts), never times:
the part is ready before the belt has carried it a map row and a profile past its tail, long before its
centre reaches the diverter of examples/station.toml; a gap of missing frames does not split a part; a
stopped belt makes no part. Frames come from the sim's renderer (an independent model of the camera)."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.daemon.windows import PartWindows
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

ROOT = Path(__file__).resolve().parents[2]
CPM = 500 / (math.pi * 30.0)          # the demo plant's counts per mm (30 mm roller, 500 counts a turn)
START = 10_000
GATE_TO_LASER = 600
PARTS = [PartSpec("cylinder", x_mm=-4.0, y_mm=40.0, radius_mm=17.0, height_mm=20.0),
         PartSpec("cylinder", x_mm=5.0, y_mm=110.0, radius_mm=18.0, height_mm=22.0, slope_deg=12.0, slope_dir_deg=40.0),
         PartSpec("cylinder", x_mm=0.0, y_mm=180.0, radius_mm=17.0, height_mm=2.4)]


@pytest.fixture(scope="module")
def scan():
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / CPM)
    # 45 mm/s, a frame every ~1.1 mm (the demo's 6-count trigger interval)
    frames = [(enc, frame) for _, enc, frame, _ in
              scan_frames(calib, PARTS, BeltMotion(speed_mm_s=45.0, wobble=0.0), fps=40.0, start_count=START)]
    return Calibration.from_dict(calib), frames


def run(calibration, frames, *, virtual, gates=True):
    """Feed frames one by one as the processing thread does; returns [(window, encoder when it was ready)]."""
    pipeline = LaserPipeline(calibration)
    windows = PartWindows(pipeline, virtual=virtual, gate_to_laser=GATE_TO_LASER, padding=20)
    edges = []
    if gates and not virtual:      # the entry gate: each part's front and tail pass it GATE_TO_LASER earlier
        for p in PARTS:
            _, _, y0, y1 = p.bounds()
            edges += [(START + int(y0 * CPM) - GATE_TO_LASER, True), (START + int(y1 * CPM) - GATE_TO_LASER, False)]
    edges.sort()
    ready = []
    for encoder, image in frames:
        while edges and edges[0][0] <= encoder:
            windows.on_gate(edges[0][1], edges.pop(0)[0])
        profile = pipeline.add_frame(image, encoder)
        ready += [(w, encoder) for w in windows.advance(encoder, profile)]
    ready += [(w, None) for w in windows.close_all()]
    return pipeline, windows, ready


def tail_count(part):
    return START + part.bounds()[3] * CPM


def test_a_part_is_ready_one_clear_profile_after_its_tail_and_before_the_diverter(scan):
    calibration, frames = scan
    pipeline, windows, ready = run(calibration, frames, virtual=False)
    assert len(ready) == len(PARTS) and all(at is not None for _, at in ready)
    step = max(np.diff([e for e, _ in frames]))
    row = math.ceil(pipeline.builder.pitch / calibration.mm_per_count)
    reject_offset = tomllib.loads((ROOT / "examples" / "station.toml").read_text())["mcu"]["reject_offset"]
    for part, (window, at) in zip(PARTS, ready):
        tail = tail_count(part)
        # decided by the map: the first profile a map row past the tail (the old rule waited for the
        # window's padding, 20 counts here, and two clear profiles more)
        assert tail <= at <= tail + row + step, (tail, at, row, step)
        centre = START + part.y_mm * CPM
        assert at < centre + reject_offset            # ready before its centre reaches the diverter
        cuts = pipeline.cut(window.start, window.end)
        # the window holds that part, whole (its centroid within 1.5 mm: the measuring is the laser's tests')
        assert len(cuts) == 1 and abs(cuts[0][0]["centre_count"] - centre) <= 1.5 * CPM
        assert window.gate_in > 0                     # the gate's window was matched (the cross-check)
    assert windows.disagreements == {"laser_only": 0, "gate_only": 0, "outline_split": 0}


def test_a_missing_gate_is_a_counted_disagreement_not_a_missing_part(scan):
    calibration, frames = scan
    _, windows, ready = run(calibration, frames, virtual=False, gates=False)
    assert len(ready) == len(PARTS)
    assert windows.disagreements["laser_only"] == len(PARTS)


def test_missing_frames_inside_a_part_do_not_split_it(scan):
    calibration, frames = scan
    middle = START + PARTS[1].y_mm * CPM
    i = int(np.argmin([abs(e - middle) for e, _ in frames]))
    gapped = frames[:i - 10] + frames[i + 10:]          # 20 frames (~22 mm of belt) never came
    _, _, ready = run(calibration, gapped, virtual=True)
    spans = [(w.gate_in, w.gate_out) for w, _ in ready]
    assert len(ready) == len(PARTS), spans
    lo, hi = spans[1]
    assert lo < middle - 20 * CPM / 2 and hi > middle + 20 * CPM / 2


def test_a_stopped_belt_makes_no_part(scan):
    calibration, frames = scan
    centre = START + PARTS[0].y_mm * CPM
    i = int(np.argmin([abs(e - centre) for e, _ in frames]))
    still = [(frames[i][0], frames[i][1])] * 60          # the part under the laser, the encoder not moving
    _, windows, ready = run(calibration, still, virtual=True)
    assert ready == []
    assert windows.outlines.skipped_standstill == 59 and windows.outlines.too_short == 1


@pytest.mark.hil
@pytest.mark.skipif(__import__("shutil").which("s51") is None, reason="s51 not installed (make setup)")
def test_polling_the_uart_only_while_a_byte_waits_changes_nothing_the_firmware_does():
    """The HIL speed-up (s51's UART input polled only while a host byte waits) against the previous method
    (polled every serial tick): the same bytes from the MCU, the same trigger pulses at the same times, the
    same motor drive, the same encoder count."""
    from stripeline.proto import uart as P
    from stripeline.sim.hil import EmulatedMcu
    from stripeline.sim.plant import Part, Scenario

    seconds = 1.2
    script = [(0.01, P.encode_command(P.CMD_SET_TRIGGER, 1, 20)), (0.02, P.encode_command(P.CMD_MOTOR, 2, True, 255))]
    script += [(0.05 + 0.1 * i, P.encode_command(P.CMD_HEARTBEAT, 0)) for i in range(12)]
    script += [(0.6, P.encode_command(P.CMD_STATUS, 3))]
    sc = Scenario(parts=[Part(30.0, 20.0, i) for i in range(3)], start_mm=10.0)
    runs = {}
    for mode in ("always", "waiting"):
        with EmulatedMcu(sc, host_script=script, duration_s=seconds, poll_uart=mode) as st:
            st.wait_until(seconds)
            runs[mode] = (bytes(st.uart_to_host), [(r.t, r.count) for r in st.plant.triggers],
                          list(st.drive_log), st.plant.count, st.bytes_moved["to_mcu"])
    always, waiting = runs["always"], runs["waiting"]
    assert len(always[0]) > 100 and len(always[1]) > 20 and always[3] > 500   # it did talk, trigger and run
    assert waiting == always
    with pytest.raises(ValueError, match="poll_uart"):
        EmulatedMcu(sc, host_script=script, poll_uart="sometimes")

"""Issue 16, what a part's result waits for: its outline closes at the first clear profile at its last high
point (not a map row later), and a frame waiting for its count is paired when its trigger report comes, not at
the next frame or a poll. Orders of events, not times (the rendered scans of test_station_latency.py check
the part ends against the renderer's truth)."""

import threading

import numpy as np

from stripeline.edge.camera.rendered import RenderedSource
from stripeline.edge.daemon.config import StationConfig
from stripeline.edge.daemon.core import EdgeDaemon
from stripeline.edge.daemon.outlines import Outlines
from stripeline.edge.store import PartStore

from station_util import SpanPipeline, wait_for


def feed(outlines, last_high, step=6):
    """Clear belt, then a part seen high over counts 100..last_high (its high points ten counts ahead of the
    sheet's foot), then clear belt; returns {count: outlines closed by that profile}."""
    closed = {}
    for c in range(step, last_high + 60, step):
        closed[c] = outlines.add(c, [(100, min(c + 10, last_high))] if 100 <= c < last_high else [])
    return closed


def test_an_outline_closes_at_the_first_clear_profile_at_its_last_high_point():
    for last_high in (200, 203, 205):
        closed = feed(Outlines(SpanPipeline(), merge_counts=8), last_high)
        at = [c for c, got in closed.items() if got]
        assert len(at) == 1 and closed[at[0]][0].last == last_high
        assert at[0] == min(c for c in closed if c >= last_high)      # the first profile there, no row later
        later = feed(Outlines(SpanPipeline(), merge_counts=8, past=3), last_high)
        assert min(c for c, got in later.items() if got) == min(c for c in later if c >= last_high + 3)


class FlatPipeline:
    """Stand-in: a profile per frame, never a part (this test is about pairing)."""

    min_padding_counts = 0
    ready_delay_counts = 0
    tops_lit_later = True

    def add_frame(self, image, encoder):
        return np.zeros(1, np.float32)

    def live(self, profile):
        return profile

    def part_spans(self, profile, gap):
        return []

    def clear_of(self, profile, start, end):
        return True

    def cut(self, start, end):
        return []

    def forget_before(self, count):
        return 0

    def reload(self, recipe_path):
        pass


def test_a_frame_waiting_for_its_count_is_paired_when_the_trigger_report_comes(tmp_path):
    cfg = StationConfig.from_dict({"station": "wake1", "zenoh": {"token": "0123456789abcdef"},
                                   "mcu": {"gate_to_laser": 10, "reject_offset": 100, "trigger_interval": 4}})
    source = RenderedSource(lambda pos, _: np.zeros((4, 4), np.uint8), queue_size=16)
    store = PartStore(tmp_path / "s.sqlite", "wake1")
    daemon = EdgeDaemon(cfg, source, FlatPipeline(), store)
    daemon.processor.REPORT_POLL_S = 600.0         # no poll finds the count: only the report's wake can
    daemon.start()
    try:
        source.trigger(0, 0.0, [])
        assert wait_for(lambda: daemon.counters.frames_captured == 1 and daemon.capture.frames.empty())
        threading.Event().wait(0.2)                 # the frame waits for its count (none has come)
        assert daemon.counters.frames_processed == 0
        daemon.on_trigger(0, 1234)                  # its trigger report, from the MCU link's thread
        assert wait_for(lambda: daemon.counters.frames_processed == 1)
        assert daemon.processor.last_encoder == 1234
    finally:
        daemon.stop()
        store.close()

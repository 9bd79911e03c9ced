"""The soak's RSS figures: within each daemon life after its warm-up, beside the overall slope; the daemon's memory."""

import json
import subprocess
import sys

import numpy as np
import pytest

from stripeline.edge.daemon import memory
from stripeline.sim.soak import RSS_STEADY_MIN_S, RSS_WARMUP_MIN_S, _longest_life, _slope, life_rss, rss_fit


def _life(seconds: float, *, t0: float = 100.0, ramp_mib: float = 12.0, leak_mib_per_h: float = 0.0,
          noise_mib: float = 0.0, seed: int = 0):
    """RSS every 2 s: a warm-up that climbs ramp_mib over its first 180 s and levels off, plus a steady leak,
    plus noise that lasts (a random walk's steps smoothed: each sample near its neighbours, as RSS is)."""
    rng = np.random.default_rng(seed)
    out, wander = [], 0.0
    for k in range(int(seconds / 2) + 1):
        t = 2.0 * k
        wander = 0.9 * wander + noise_mib * rng.standard_normal()
        out.append((t0 + t, 130.0 + ramp_mib * min(1.0, t / 180.0) + leak_mib_per_h * t / 3600.0 + wander))
    return out


def test_a_warm_up_that_levels_off_is_not_reported_as_a_leak():
    f = life_rss(_life(900), warmup_s=200.0)
    # the first 30 s on: the warm-up's climb reads as a creep of tens of MiB/h
    assert f["rss_slope_after_30s_mib_per_h"] > 15.0
    assert f["rss_slope_after_warmup_mib_per_h"] == pytest.approx(0.0, abs=0.05)
    assert f["rss_first_warm_last_mib"] == [130.0, 142.0, 142.0]
    assert f["life_s"] == 900.0 and f["peak_rss_mib"] == 142.0
    assert f["rss_warmup_s"] == 200.0 and f["rss_rise_after_warmup_mib"] == 0.0
    assert f["rss_after_warmup"]["samples"] == 351


def test_the_warm_up_is_the_lifes_own_and_never_shorter_than_the_minimum():
    # a warm-up taken too early (the climb still going) reads as growth: the life's measured one does not
    early = life_rss(_life(900), warmup_s=RSS_WARMUP_MIN_S)
    assert early["rss_slope_after_warmup_mib_per_h"] > 3.0
    assert life_rss(_life(900), warmup_s=10.0)["rss_warmup_s"] == RSS_WARMUP_MIN_S
    never = life_rss(_life(900), warmup_s=None)          # its bounded containers never all filled
    assert never["rss_slope_after_warmup_mib_per_h"] is None and never["rss_after_warmup"] is None
    assert never["rss_slope_after_30s_mib_per_h"] > 0


def test_a_leak_after_the_warm_up_is_its_slope():
    f = life_rss(_life(1500, leak_mib_per_h=30.0), warmup_s=200.0)
    assert f["rss_slope_after_warmup_mib_per_h"] == pytest.approx(30.0, abs=0.1)
    assert f["rss_rise_after_warmup_mib"] == pytest.approx(30.0 * (1300 - 60) / 3600, abs=0.3)


def test_the_error_is_widened_for_samples_that_are_not_independent():
    # a flat life whose RSS wanders (each sample near the last): a 4-minute fit reads tens of MiB/h, and its
    # error must say so (a naive one, as if the 120 samples were independent, is ~3x too small)
    wrong = 0
    slopes = []
    for seed in range(40):
        fit = life_rss(_life(460, noise_mib=0.3, seed=seed), warmup_s=220.0)["rss_after_warmup"]
        slopes.append(fit["mib_per_h"])
        assert fit["independent_samples"] < fit["samples"] / 3
        wrong += abs(fit["mib_per_h"]) > 2.0 * fit["se_mib_per_h"]
    assert np.std(slopes) > 5.0
    assert wrong <= 6               # ~5 % expected beyond two errors (naive errors: 22 of the 40)


def test_a_life_too_short_for_a_slope_after_its_warm_up_says_none():
    short = life_rss(_life(200.0 + RSS_STEADY_MIN_S - 10), warmup_s=200.0)
    assert short["rss_slope_after_warmup_mib_per_h"] is None and short["rss_after_warmup"] is None
    assert short["rss_slope_after_30s_mib_per_h"] > 0
    assert life_rss([], warmup_s=None)["rss_slope_after_warmup_mib_per_h"] is None


def test_the_longest_life_is_named():
    lives = [life_rss(_life(500, leak_mib_per_h=60.0), warmup_s=200.0), life_rss(_life(120, t0=700.0), warmup_s=None)]
    out = _longest_life(lives)
    assert out["rss_longest_life"] == 0 and out["rss_longest_life_s"] == 500.0
    assert out["rss_slope_longest_life_after_warmup_mib_per_h"] == pytest.approx(60.0, abs=0.1)
    assert out["rss_longest_life_warmup_s"] == 200.0
    assert out["rss_slope_longest_life_after_warmup_samples"] == 151
    assert _longest_life([]) == {}


def test_lives_pooled_each_at_its_own_level():
    a = [(t, 100.0 + 10.0 * t / 3600) for t in range(0, 600, 2)]
    b = [(t, 140.0 + 10.0 * t / 3600) for t in range(700, 1000, 2)]    # a fresh process, 40 MiB higher
    fit = rss_fit([a, b])
    assert fit["mib_per_h"] == pytest.approx(10.0, abs=0.05) and fit["samples"] == len(a) + len(b)
    assert rss_fit([a + b])["mib_per_h"] > 50.0        # one line through both: the step read as growth
    assert rss_fit([[(0.0, 1.0)], [(5.0, 2.0)]]) is None


def test_slope_is_per_hour_least_squares():
    assert _slope([(0.0, 1.0), (1800.0, 2.0), (3600.0, 3.0)]) == pytest.approx(2.0)
    assert _slope([(0.0, 1.0), (1.0, 5.0)]) == 0.0          # fewer than 3 samples


def test_memory_snapshot_names_anonymous_file_heap_and_arenas():
    s = memory.snapshot()
    assert s["rss_mib"] > 0 and 0 < s["anonymous_mib"] <= s["rss_mib"]
    assert s["threads"] >= 1 and s["fds"] >= 3
    assert s["arenas"] >= 1 and len(s["arena_mib"]) == s["arenas"]
    assert s["heap_in_use_mib"] > 0 and s["heap_free_mib"] >= 0
    assert abs(memory.rss_mib() - s["rss_mib"]) < 64


_FRAGMENT = r"""
import json, threading
from stripeline.edge.daemon import memory
keep = []
together = threading.Barrier(4)
def work():
    # 64 KiB blocks (below glibc's mmap threshold: they come from the thread's arena), every 16th kept: the
    # arena's pages between the kept ones are free but stay resident
    blocks = [bytearray(65536) for _ in range(800)]
    # all four alive with their blocks at once, so each has an arena of its own: on a loaded machine a thread
    # could end before the next began, which then reused its arena and its free pages (CI read 138 of 187 MiB)
    together.wait()
    keep.extend(blocks[::16])
threads = [threading.Thread(target=work) for _ in range(4)]
[t.start() for t in threads]
[t.join() for t in threads]
before = memory.snapshot()
trimmed = memory.trim()
after = memory.snapshot()
print(json.dumps({"before": before, "after": after, "trimmed": trimmed, "kept": len(keep)}))
"""


def test_trim_gives_the_free_pages_of_every_threads_arena_back():
    # in a process of its own: the pattern a daemon's threads leave (freed temporaries between live blocks)
    out = json.loads(subprocess.run([sys.executable, "-c", _FRAGMENT], capture_output=True, text=True, check=True,
                                    timeout=60).stdout)
    before, after = out["before"], out["after"]
    freed_mib = 4 * 800 * 65536 * (15 / 16) / 2**20           # 187.5 MiB freed, 12.5 MiB kept
    assert out["trimmed"] is True and out["kept"] == 200
    assert before["arenas"] >= 2                               # the threads had arenas of their own
    assert before["heap_free_mib"] > 0.8 * freed_mib           # freed, but held by glibc ...
    assert before["anonymous_mib"] - after["anonymous_mib"] > 0.8 * freed_mib   # ... until trimmed
    assert after["heap_in_use_mib"] == pytest.approx(before["heap_in_use_mib"], abs=2.0)


def test_the_daemon_trims_its_heap_shows_its_rss_and_keeps_a_bounded_few_results(tmp_path):
    from stripeline.edge.camera.rendered import RenderedSource
    from stripeline.edge.daemon.core import EdgeDaemon
    from stripeline.edge.store import PartStore

    from station_util import wait_for
    from test_station_daemon_core import HeightPipeline, ScriptedMcu, config

    source = RenderedSource(lambda pos, _: np.full((6, 6), pos, np.float32), queue_size=10_000)
    store = PartStore(tmp_path / "s.sqlite", "core1")
    daemon = EdgeDaemon(config(queue_frames=10_000), source, HeightPipeline(), store, mcu=ScriptedMcu())
    assert daemon.finisher.results.maxlen == EdgeDaemon.RESULTS_KEEP <= 200
    daemon.start()
    try:
        assert "memory" in daemon._threads and daemon._threads["memory"].is_alive()
        # its first round runs at the start: RSS in status (as the dashboard gets it), the trim timed
        assert wait_for(lambda: daemon.status()["counters"]["rss_mib"] > 0, timeout=10)
        c = daemon.status()["counters"]
        assert 0 < c["rss_mib"] < 64 * 1024 and 0 <= c["memory_trim_max_ms"] < 10_000
        assert c["rss_mib"] == pytest.approx(memory.rss_mib(), rel=0.5)
    finally:
        daemon.stop()
        store.close()
    assert not daemon._threads["memory"].is_alive()     # stop ends it at once, not after its 30 s wait


_ARENAS = r"""
import json, os, sys, threading
from stripeline.edge.daemon import memory
set_ = memory.tune(arena_max=int(sys.argv[1])) if sys.argv[1] != "-" else {}
keep = []
go = threading.Barrier(6)
def work():
    go.wait()                                   # all at once: contention is what makes glibc open arenas
    for _ in range(2000):
        keep.append(bytearray(4096))
threads = [threading.Thread(target=work) for _ in range(6)]
[t.start() for t in threads]
[t.join() for t in threads]
print(json.dumps({"set": set_, "arenas": memory.snapshot()["arenas"]}))
"""


def _arenas(arg, env=None):
    import os
    return json.loads(subprocess.run([sys.executable, "-c", _ARENAS, arg], capture_output=True, text=True, check=True,
                                     timeout=60, env={**os.environ, **(env or {})}).stdout)


def test_tune_caps_the_arenas_the_threads_take_and_leaves_the_environments_setting_alone():
    capped = _arenas("2")
    assert capped["set"] == {"arena_max": 2} and capped["arenas"] <= 2
    assert _arenas("-")["arenas"] > 2          # uncapped, six busy threads take arenas of their own
    # a MALLOC_ARENA_MAX in the environment is the operator's: not overridden
    assert _arenas("2", {"MALLOC_ARENA_MAX": "3"})["set"] == {}

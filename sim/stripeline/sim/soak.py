"""`make soak`: the whole emulated station at full speed for a set time, with faults injected; prints JSON.

    .venv/bin/python -m stripeline.sim.soak --duration 600 [--seed 1] [--out out/soak.json]
        [--one-life] [--probe out/probe.jsonl --probe-every 10]

The station is the demo's (the firmware in s51 under the plant, the renderer as the camera, the edge daemon
with its store and Zenoh publisher) at its full belt speed, paced to the wall clock, plus a Zenoh subscriber
that counts what is delivered. The daemon runs in a process of its own (each life a fresh one, as a restarted
service is: its RSS is the daemon's), fed the plant's trigger pulses; the subscriber in another. The firmware
is the `make -C mcu wrap` build, whose encoder count and uptime start 4096 before their u32 wraps, so every
MCU life crosses both. Over the run, at fixed fractions of it:

  line noise      1 % of the UART bytes corrupted, each way, for a tenth of the run
  disk full       the store's budget (store.limits.max_mb) set to what it uses, for a tenth of the run
  mcu silent      s51 killed (SIGKILL) for 2.5 s, then a fresh one powered on
  subscriber      the subscriber's callback stalls for 5 s (Zenoh back-pressure reaches the publisher)
  daemon restart  the daemon's process killed (SIGKILL; the MCU stops the belt 400 ms later), then a new one
                  started on the same store and MCU (not with --one-life: one daemon for the whole run)

The oracle (`account`) names what became of every part the plant passed: measured, published as not
measured with the daemon's reason, or lost (no record at all; the JSON lists each with the injection active
when it passed), and counts parts with two records and records on no part.
What cannot be injected is listed, with why, in the JSON's "not_injected". The daemon's RSS is sampled every
2 s: its slope over the run, and within each life after its first 30 s and after its warm-up (the time its
bounded containers were all full, measured in each life: see RSS_WARMUP_MIN_S), with its error.
`--probe` has each daemon write what it holds (native memory, threads, fds, its containers' sizes: `probe`).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import shutil
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

from stripeline.proto.argtypes import finite_float, int_range

# when each injection starts, as a fraction of the run, and how long it lasts (fraction, or seconds if > 1)
# The restart late (RESTART_LAST_S before the end, or at 0.75 of a short run), so the first daemon life is long
# enough for an RSS slope after its warm-up, and the full disk (its held parts are freed when it ends) within that
# warm-up: a burst a minute before the life's end would read as a slope of tens of MiB/h over so short a span
PLAN = (("line_noise", 0.10, 0.10), ("disk_full", 0.20, 0.10), ("mcu_silent", 0.32, 2.5),
        ("subscriber_stall", 0.40, 5.0), ("daemon_restart", 0.75, 0.0))
RESTART_LAST_S = 90.0    # the second life: enough for the journal's parts and new ones measured by the new daemon
WRAP_FIRMWARE = Path(__file__).resolve().parents[3] / "mcu" / "build" / "wrap" / "conveyor.ihx"
RSS_EVERY_S = 2.0
END_MARGIN_MM = 10.0     # past the laser at the end: beyond it a part's window can have closed (its padding is ~2 mm)
# A daemon's RSS climbs for its first minutes (glibc's arenas reaching their working size in each thread, Python's
# and SQLite's caches, the bounded lists filling) and is then flat (docs/station.md, "Memory": a 25-minute life
# probed every 15 s). Its warm-up is measured in each life: the time its bounded containers that fill at the
# station's rates are all full (`bounded_full`: the trigger counts 4096, the timed counts 2048 statuses, the kept
# results 100; full at 216, 353 and 292 s in that life, its anonymous memory flat from 322 s, its Python blocks
# from ~440 s), never less than RSS_WARMUP_MIN_S. The slope after it is given for lives with RSS_STEADY_MIN_S of
# samples after it, with its standard error: the 2-s samples are far from independent (a burst of frames, a trim,
# a full disk's held parts freed), so the error counts the independent samples the residuals' lag-1
# autocorrelation leaves (n (1 - r) / (1 + r)), and a slope is ~0 when it is within about two errors of 0
RSS_WARMUP_MIN_S = 120.0
RSS_STEADY_MIN_S = 120.0


def _rss_mib(pid: int | str = "self") -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _slope(samples: list[tuple[float, float]]) -> float:
    """Least-squares slope of (t_s, value), per hour; 0 with fewer than 3 samples."""
    fit = rss_fit([list(samples)])
    return fit["mib_per_h"] if fit else 0.0


def rss_fit(lives: list[list[tuple[float, float]]]) -> dict | None:
    """One least-squares slope through several runs of (t_s, MiB) samples, each with its own level (a fresh
    process starts elsewhere), per hour, with its standard error from the residuals, widened for their
    autocorrelation (lag 1, within each run: `independent_samples` = n (1 - r) / (1 + r), r >= 0).
    None with fewer than 3 samples in all (or no spread in time)."""
    runs = [r for r in lives if len(r) >= 2]
    n = sum(len(r) for r in runs)
    if n < 3:
        return None
    sxx = sxy = 0.0
    centred = []
    for r in runs:
        mt = sum(t for t, _ in r) / len(r)
        mv = sum(v for _, v in r) / len(r)
        c = [(t - mt, v - mv) for t, v in r]
        sxx += sum(t * t for t, _ in c)
        sxy += sum(t * v for t, v in c)
        centred.append(c)
    if sxx <= 0.0:
        return None
    b = sxy / sxx
    res = [[v - b * t for t, v in c] for c in centred]
    sse = sum(e * e for rr in res for e in rr)
    dof = n - len(runs) - 1
    lag = sum(rr[k] * rr[k - 1] for rr in res for k in range(1, len(rr)))
    r1 = min(0.95, max(0.0, lag / sse)) if sse > 0 else 0.0
    n_eff = max(3.0, n * (1.0 - r1) / (1.0 + r1))
    se = (sse / dof / sxx) ** 0.5 * (n / n_eff) ** 0.5 if dof > 0 else float("inf")
    return {"mib_per_h": round(3600.0 * b, 1), "se_mib_per_h": round(3600.0 * se, 1), "samples": n,
            "independent_samples": round(n_eff, 1), "lag1_autocorrelation": round(r1, 2),
            "span_s": round(sum(r[-1][0] - r[0][0] for r in runs), 1)}


def life_rss(rss: list[tuple[float, float]], *, warmup_s: float | None) -> dict:
    """One daemon life's RSS figures from its (t_s, MiB) samples: peak, first/after warm-up/last, the slope after
    its first 30 s (its imports and first parts) and after its warm-up (`warmup_s` from its start, at least
    RSS_WARMUP_MIN_S; None: its bounded containers never all filled) with the fit's error and sample counts.
    The figures after the warm-up are None when fewer than RSS_STEADY_MIN_S of samples follow it: too short a
    span for a slope to mean anything. `rss_rise_after_warmup_mib`: the last minute's median less the first
    minute's after the warm-up (what the memory did, whatever the fit)."""
    empty = {"life_s": 0.0, "peak_rss_mib": 0.0, "rss_first_warm_last_mib": None, "rss_warmup_s": warmup_s,
             "rss_slope_after_30s_mib_per_h": None, "rss_slope_after_warmup_mib_per_h": None,
             "rss_after_warmup": None, "rss_rise_after_warmup_mib": None}
    if not rss:
        return empty
    t0 = rss[0][0]
    warm_from = None if warmup_s is None else max(float(warmup_s), RSS_WARMUP_MIN_S)
    warm = [] if warm_from is None else [x for x in rss if x[0] >= t0 + warm_from]
    long_enough = bool(warm) and warm[-1][0] - warm[0][0] >= RSS_STEADY_MIN_S
    fit = rss_fit([warm]) if long_enough else None
    rise = None
    if long_enough:
        import statistics
        first = [v for t, v in warm if t <= warm[0][0] + 60.0]
        last = [v for t, v in warm if t >= warm[-1][0] - 60.0]
        rise = round(statistics.median(last) - statistics.median(first), 1)
    return {**empty, "life_s": round(rss[-1][0] - t0, 1), "peak_rss_mib": round(max(v for _, v in rss), 1),
            "rss_first_warm_last_mib": [round(rss[0][1], 1), round(warm[0][1], 1) if warm else None,
                                        round(rss[-1][1], 1)],
            "rss_warmup_s": None if warm_from is None else round(warm_from, 1),
            "rss_slope_after_30s_mib_per_h": round(_slope([x for x in rss if x[0] >= t0 + 30.0]), 1),
            "rss_slope_after_warmup_mib_per_h": fit["mib_per_h"] if fit else None,
            "rss_after_warmup": fit, "rss_rise_after_warmup_mib": rise}


def warm_samples(rss: list[tuple[float, float]], warmup_s: float | None) -> list[tuple[float, float]]:
    """A life's samples after its warm-up (as life_rss takes them); [] when its warm-up never ended."""
    if not rss or warmup_s is None:
        return []
    return [x for x in rss if x[0] >= rss[0][0] + max(float(warmup_s), RSS_WARMUP_MIN_S)]


def _longest_life(lives: list[dict]) -> dict:
    """The longest daemon life's RSS figures, under names saying so (the one a month-long daemon is like)."""
    if not lives:
        return {}
    i = max(range(len(lives)), key=lambda k: lives[k].get("life_s", 0.0))
    life = lives[i]
    fit = life.get("rss_after_warmup") or {}
    return {"rss_longest_life": i, "rss_longest_life_s": life.get("life_s"),
            "rss_longest_life_warmup_s": life.get("rss_warmup_s"),
            "rss_longest_life_first_warm_last_mib": life.get("rss_first_warm_last_mib"),
            "rss_slope_longest_life_after_30s_mib_per_h": life.get("rss_slope_after_30s_mib_per_h"),
            "rss_slope_longest_life_after_warmup_mib_per_h": life.get("rss_slope_after_warmup_mib_per_h"),
            "rss_slope_longest_life_after_warmup_se_mib_per_h": fit.get("se_mib_per_h"),
            "rss_slope_longest_life_after_warmup_samples": fit.get("samples"),
            "rss_slope_longest_life_after_warmup_independent_samples": fit.get("independent_samples"),
            "rss_rise_longest_life_after_warmup_mib": life.get("rss_rise_after_warmup_mib")}


def account(centres_mm: list[float], lengths_mm: list[float], passed: list[int], records, count_map,
            mm_per_count: float, belt_times, injected: list[dict], *, past_diverter=(),
            margin_mm: float = 10.0) -> dict:
    """The oracle: which plant part each record is, and what became of every part that passed the laser.

    `centres_mm[i]` is the belt travel at which part i's centre is under the laser (the scene's own numbers),
    `records` (life, centre count, uid, why not measured or None[, a reject was scheduled]) what the daemons
    handed on, `count_map`
    (life, count, belt_mm) samples of each daemon's count beside the plant's belt. A record's centre count
    becomes belt travel through the samples of its own life nearest in count (the offset between the two
    changes at an MCU reset and a new daemon), then the part whose centre is within half its length plus
    `margin_mm` of it (the gaps between parts are wider than the margin). Every passed part is `measured`,
    `not_measured` (published with the daemon's reason) or `lost` (no record at all: named with the
    injection active around its passage); a record on no part is a `phantom`, a second one a `duplicate`.
    `rejects_due`: the parts of `past_diverter` (they have reached the diverter) whose record asked for one."""
    import bisect
    import statistics

    lives: dict[int, list[tuple[int, float]]] = {}
    for life, count, belt in count_map:
        lives.setdefault(life, []).append((count, belt - count * mm_per_count))
    for v in lives.values():
        v.sort()
    order = sorted(range(len(centres_mm)), key=lambda i: centres_mm[i])
    ys = [centres_mm[i] for i in order]
    on: dict[int, list[tuple[str, str | None]]] = {}
    phantoms = []
    rejected = set()
    for life, centre, uid, why, *reject in records:
        samples = lives.get(life)
        if not samples:
            phantoms.append({"uid": uid, "why": "no count samples in its life"})
            continue
        k = bisect.bisect_left(samples, (centre, float("-inf")))
        near = samples[max(0, k - 3):k + 3]
        belt = centre * mm_per_count + statistics.median(off for _, off in near)
        j = bisect.bisect_left(ys, belt)
        best = min((c for c in (j - 1, j) if 0 <= c < len(ys)), key=lambda c: abs(ys[c] - belt), default=None)
        if best is None or abs(ys[best] - belt) > lengths_mm[order[best]] / 2 + margin_mm:
            phantoms.append({"uid": uid, "belt_mm": round(belt, 1), "not_measured": why})
            continue
        on.setdefault(order[best], []).append((uid, why))
        if reject and reject[0]:
            rejected.add(order[best])
    times = [t for t, _ in belt_times]
    belts = [b for _, b in belt_times]
    out = {"measured": 0, "not_measured": [], "lost": [], "duplicates": [], "phantoms": phantoms,
           "rejects_due": len(rejected & set(past_diverter))}
    for i in passed:
        got = on.get(i, [])
        if len(got) > 1:
            out["duplicates"].append({"part": i, "records": len(got)})
        if any(why is None for _, why in got):
            out["measured"] += 1
            continue
        k = min(bisect.bisect_left(belts, centres_mm[i]), len(times) - 1) if times else None
        at = round(times[k], 1) if k is not None else None
        if got:
            out["not_measured"].append({"part": i, "at_s": at, "reason": got[0][1]})
            continue
        during = [x["what"] for x in injected
                  if at is not None and x["at_s"] - 3.0 <= at <= x["at_s"] + x["for_s"] + 3.0]
        out["lost"].append({"part": i, "at_s": at, "during": during or None})
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Subscriber:
    """A plant PC's view, in a process of its own (as it would be: a subscriber in the daemon's process shares
    its Zenoh runtime, so its stall would stall the station's Zenoh from inside): every part record the
    station delivers, de-duplicated by uid; `stall(s)` makes its callback sleep (a subscriber that stops
    reading, whose back-pressure reaches the publisher over TCP)."""

    def __init__(self, endpoint: str, station: str) -> None:
        import subprocess

        self.uids: set[str] = set()
        self.received = 0
        self.duplicates = 0
        self._lock = threading.Lock()
        self.proc = subprocess.Popen([sys.executable, "-m", "stripeline.sim.soak", "--subscriber", endpoint,
                                      station], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, name="soak-subscriber", daemon=True)
        self._reader.start()
        if not self._ready.wait(30.0):
            raise RuntimeError("the soak's subscriber process did not start within 30 s")

    def _read(self) -> None:
        for line in self.proc.stdout:
            key = line.strip()
            if key == "ready":
                self._ready.set()
                continue
            with self._lock:
                self.received += 1
                if key in self.uids:
                    self.duplicates += 1
                else:
                    self.uids.add(key)

    def stall(self, seconds: float) -> None:
        self.proc.stdin.write(f"stall {seconds}\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        try:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.close()
            self.proc.wait(15.0)
        except Exception:   # (a child that will not end is killed: it must not outlive the soak)
            self.proc.kill()
            self.proc.wait(5.0)
        self._reader.join(5.0)


def subscriber_main(endpoint: str, station: str) -> int:
    """The subscriber process: prints each part record's uid on a line; reads `stall S` and `quit` on stdin."""
    from stripeline.proto.keys import StationKeys
    from stripeline.proto.session import close_session, open_session

    stall_until = [0.0]
    out_lock = threading.Lock()

    def on_part(sample) -> None:
        while time.monotonic() < stall_until[0]:
            time.sleep(0.05)
        try:
            record = json.loads(bytes(sample.payload.to_bytes()))
            key = record.get("uid") or f"{record.get('boot_id')}:{record.get('seq')}"
        except (ValueError, AttributeError):
            return
        with out_lock:
            print(key, flush=True)

    session = open_session("peer", [endpoint], [])
    sub = session.declare_subscriber(StationKeys(station).part, on_part)
    print("ready", flush=True)
    try:
        for line in sys.stdin:
            cmd = line.split()
            if cmd[:1] == ["stall"] and len(cmd) == 2:
                stall_until[0] = time.monotonic() + float(cmd[1])
            elif cmd[:1] == ["quit"]:
                break
    finally:
        sub.undeclare()
        close_session(session)
    return 0


class DaemonLife:
    """One daemon life in a process of its own (`--daemon`): the demo's station on the shared MCU and store.
    Its camera is fed the plant's trigger pulses through stdin (`t index belt_mm`), as the MCU's trigger line
    would expose a real one; commands `disk_full`, `disk_ok`, `stop`, `end` on stdin too. It answers JSON
    lines (a part, a frame's count beside its belt travel, its life's figures), each handed to `on_message`.
    `kill()` is SIGKILL."""

    def __init__(self, args: list, on_message) -> None:
        import subprocess

        self.on_message = on_message
        self._lock = threading.Lock()
        self.proc = subprocess.Popen([sys.executable, "-m", "stripeline.sim.soak", "--daemon", json.dumps(args)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read, name="soak-daemon-out", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if isinstance(msg, dict):
                self.on_message(msg)

    def send(self, line: str) -> None:
        with self._lock:
            try:
                self.proc.stdin.write(line + "\n")
            except (BrokenPipeError, ValueError, OSError):
                pass                     # the life is over (killed): its triggers go nowhere, as a dead camera's

    def trigger(self, index: int, belt_mm: float) -> None:
        self.send(f"t {index} {belt_mm!r}")

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(10.0)
        self._reader.join(5.0)

    def end(self, timeout: float = 60.0) -> None:
        self.send("end")
        try:
            self.proc.wait(timeout)
        except Exception:   # (one that will not end is killed: it must not outlive the soak)
            self.proc.kill()
            self.proc.wait(5.0)
        self._reader.join(5.0)


def daemon_main(args: list) -> int:
    """A daemon life (see DaemonLife): the station of `Soak._start_daemon`, talking JSON lines on stdout."""
    from stripeline.edge.camera.rendered import RenderedSource
    from stripeline.edge.daemon.station import Station

    from .demo import DemoGeometry, DemoScene

    duration, seed, workdir, mcu_url, endpoint, *more = args
    probe_every = float(more[0]) if more and more[0] else 0.0
    workdir = Path(workdir)
    scene = DemoScene(n_parts=max(200, int(duration * 2)), seed=seed, geometry=DemoGeometry())
    out_lock = threading.Lock()

    def say(msg: dict) -> None:
        with out_lock:
            sys.stdout.write(json.dumps(msg, default=str) + "\n")
            sys.stdout.flush()

    def on_part(result) -> None:
        r = result.record
        centre = r.get("centre_count")
        if centre is None:
            centre = (r.get("encoder_start", 0) + r.get("encoder_end", 0)) / 2
        say({"part": {"uid": r.get("uid") or f"{r.get('boot_id')}:{r.get('seq')}", "centre": centre,
                      "not_measured": r.get("not_measured"), "reject": r.get("reject_at") is not None,
                      # (for a person tracing a lost or doubled part: the window and the gate's counts)
                      "span": [r.get("encoder_start"), r.get("encoder_end")],
                      "gate": [r.get("gate_in"), r.get("gate_out")], "review": (r.get("review") or "")[:80]}})

    source = RenderedSource(scene.render, queue_size=32, block=True)
    config = scene.station_config(workdir, mcu_url, [endpoint], (), "peer", store=workdir / "soak.sqlite")
    extra: dict = {}
    # the oracle's map from counts to the plant's belt: the count the daemon gave a frame, beside the belt
    # travel that frame was rendered at (exact, whatever the lag between the daemon and the plant)
    belts: collections.OrderedDict[int, float] = collections.OrderedDict()
    paired: list = [None]
    with Station(config, source=source, on_part=on_part) as st:
        d = st.daemon
        stop = threading.Event()
        count_of = d.counts.count_of

        def noting_count_of(frame):
            count = count_of(frame)
            if count is not None:
                belt_mm = belts.get(frame.index)
                if belt_mm is not None:
                    paired[0] = (count, belt_mm)
            return count

        d.counts.count_of = noting_count_of

        def bounded() -> list:
            # the bounded containers that fill at the station's rates (the warm-up's end: RSS_WARMUP_MIN_S)
            return [[len(d.counts.triggers._counts), d.counts.triggers._keep],
                    [len(d.counts.times._t), d.counts.times._t.maxlen],
                    [len(d.finisher.results), d.finisher.results.maxlen]]

        def figures() -> dict:
            return {"parts": d.counters.parts, "bounded": bounded(), "published": st.publisher.published,
                    "rejects_scheduled": d.counters.rejects_scheduled,
                    "counters": {k: v for k, v in dataclasses.asdict(d.counters).items()
                                 if k in ("dropped_capture", "dropped_processing", "trigger_gaps", "triggers_inferred",
                                          "triggers_estimated", "empty_windows", "parts_not_measured", "rejects_late",
                                          "frames_processed", "rss_mib", "memory_trimmed", "memory_trim_max_ms")}
                    | d.processor.tallies() | {"source_dropped": d.source.dropped,
                                               "too_short": d.windows.outlines.too_short, **d.windows.disagreements,
                                               "resumed_measured": d.windows.resumed_measured},
                    "faults_raised": d.faults.raised, "faults_cleared": d.faults.cleared,
                    "faults": list(d.faults)[-12:], "mcu": _jsonable(st.mcu.info()) if st.mcu else None, "malloc": st.malloc,
                    **extra}

        def report() -> None:
            # a frame's count and belt travel often (the soak's map from counts to the plant), the figures now and then
            n = 0
            last = None
            published = 0
            while not stop.wait(0.25):
                if paired[0] is not None and paired[0] != last:
                    last = paired[0]
                    say({"pair": list(last)})
                n += 1
                # also as soon as a part is published: a life ended by SIGKILL keeps only its last report, and
                # its count of parts published must not miss the ones of its last seconds
                if n % 8 == 0 or st.publisher.published != published:
                    published = st.publisher.published
                    say({"life": figures()})
                if probe_every and n % max(1, round(probe_every / 0.25)) == 0:
                    say({"mem": probe(st)})

        threading.Thread(target=report, name="soak-report", daemon=True).start()
        limits = st.store.limits
        for line in sys.stdin:
            cmd = line.split()
            if not cmd:
                continue
            if cmd[0] == "t" and len(cmd) == 3:
                belts[int(cmd[1])] = float(cmd[2])
                while len(belts) > 8192:
                    belts.popitem(last=False)
                source.trigger(int(cmd[1]), float(cmd[2]), None)
            elif cmd[0] == "disk_full":
                used_mb = st.store.stats()["store_bytes"] / 1e6
                st.store.limits = dataclasses.replace(limits, max_mb=max(used_mb, 0.001))
                extra["disk_full_mb"] = round(used_mb, 3)
            elif cmd[0] == "disk_ok":
                st.store.limits = limits
            elif cmd[0] == "stop":
                try:
                    d.controls.stop({})
                except Exception as exc:  # reported: a stop the MCU refused is a finding
                    extra["stop_error"] = repr(exc)
            elif cmd[0] == "end":
                break
        stop.set()
        say({"life": figures()})
    return 0


def probe(root) -> dict:
    """What a daemon process holds (`--probe`): its native memory (memory.snapshot), the Python heap's blocks and
    objects, the types most numerous, and every container reachable from the station (4 attributes deep) with
    8 or more items, or array of 1 MB or more: a growing one is named by its path."""
    import gc

    import numpy as np

    from stripeline.edge.daemon import memory

    sizes: dict[str, int] = {}
    seen: set[int] = set()
    todo = [("st", root, 0)]
    while todo:
        path, obj, depth = todo.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            if obj.nbytes >= 1 << 20:
                sizes[path + ":bytes"] = int(obj.nbytes)
            continue
        if isinstance(obj, (list, tuple, dict, set, frozenset, collections.deque, bytes, bytearray)):
            try:
                n = len(obj)
            except TypeError:
                n = 0
            if n >= 8:
                sizes[path] = n
            if isinstance(obj, (bytes, bytearray)) or depth >= 5:
                continue
            items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else ()
            for k, v in list(items)[:64]:
                todo.append((f"{path}[{k!r}]"[:160], v, depth + 1))
            continue
        if depth >= 5 or isinstance(obj, (type, type(sys), type(probe))):
            continue
        attrs = getattr(obj, "__dict__", None)
        if isinstance(attrs, dict):
            for k, v in list(attrs.items()):
                todo.append((f"{path}.{k}", v, depth + 1))
    objs = gc.get_objects()
    types = collections.Counter(type(o).__name__ for o in objs)
    cpu = os.times()
    return {"t": time.monotonic(), "cpu_user_s": cpu.user, "cpu_sys_s": cpu.system, **memory.snapshot(), "py_blocks": sys.getallocatedblocks(), "py_objects": len(objs),
            "py_types": dict(types.most_common(12)), "python_threads": sorted(t.name for t in threading.enumerate()),
            "sizes": dict(sorted(sizes.items(), key=lambda kv: -kv[1])[:60])}


class Soak:
    """One run: the emulated MCU lives for the whole run; the daemon (a Station) may be restarted."""

    def __init__(self, duration_s: float, *, seed: int = 1, workdir: Path, one_life: bool = False,
                 probe_every_s: float = 0.0, probe_out: Path | None = None) -> None:
        from .demo import DemoGeometry, DemoScene

        self.one_life = one_life            # no daemon restart: one life for the whole run (its RSS curve)
        self.probe_every_s = probe_every_s  # > 0: each daemon reports what it holds (probe()) this often
        self.probe_out = probe_out          # ... as JSON lines in this file

        self.duration = float(duration_s)
        self.workdir = workdir
        self.scene = DemoScene(n_parts=max(200, int(duration_s * 2)), seed=seed, geometry=DemoGeometry())
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        self.seed = seed
        self.life: DaemonLife | None = None
        self._life_info: dict = {}
        self._life_rss: list[tuple[float, float]] = []
        self._life_t0 = 0.0
        self._life_full_s: float | None = None
        self._warm_rss: list[list[tuple[float, float]]] = []   # each life's samples after its warm-up
        self.trigger_base = 0            # plant pulses before the current daemon's camera opened
        self.lives: list[dict] = []      # per daemon life: its counters and faults when it ended
        # every record the daemons handed on, compact: (life, centre count, uid, why not measured or None)
        self.records: list[tuple[int, float, str, str | None]] = []
        # (life, a frame's count, the belt_mm it was taken at) and (t_s, belt_mm): the oracle's maps from a
        # record's counts to the plant part it is, and from a part's passage to the wall time it passed
        self.count_map: collections.deque[tuple[int, int, float]] = collections.deque(maxlen=400_000)
        self.belt_times: collections.deque[tuple[float, float]] = collections.deque(maxlen=400_000)
        self.injected: list[dict] = []
        self.not_injected: list[dict] = []
        # one sample per RSS_EVERY_S: bounded too (~55 h of them), a soak may run for days
        # the daemon's RSS (its process: each life a fresh one, as a restarted service is) and the soak's own
        self.rss: collections.deque[tuple[float, float]] = collections.deque(maxlen=100_000)
        self.rss_soak: collections.deque[tuple[float, float]] = collections.deque(maxlen=100_000)
        self.rss_s51: collections.deque[float] = collections.deque(maxlen=100_000)
        self._lock = threading.Lock()

    # ---- the station: each daemon life a process of its own ----

    def _on_trigger(self, index: int, count: int, belt_mm: float) -> None:
        life = self.life
        if life is not None:
            life.trigger(index - self.trigger_base, belt_mm)

    def _on_message(self, life_index: int, msg: dict) -> None:
        """A line from a daemon process: a part record, a frame's count and belt travel, or its life's figures."""
        if "part" in msg:
            r = msg["part"]
            with self._lock:
                self.records.append((life_index, float(r["centre"]), r["uid"], r.get("not_measured"),
                                     bool(r.get("reject"))))
        elif "pair" in msg:
            count, belt_mm = msg["pair"]
            with self._lock:
                self.count_map.append((life_index, int(count), float(belt_mm)))
        elif "life" in msg:
            self._life_info = msg["life"]
            full = msg["life"].get("bounded")
            if self._life_full_s is None and full and all(n >= bound for n, bound in full):
                self._life_full_s = round(time.monotonic() - self._life_t0, 1)
        elif "mem" in msg and self.probe_out is not None:
            with self._lock, open(self.probe_out, "a") as f:
                f.write(json.dumps({"life": life_index, "at_s": round(time.monotonic() - self.t0, 1), **msg["mem"]})
                        + "\n")

    def _start_daemon(self) -> None:
        self.trigger_base = self.mcu.plant.pulses["trigger"]   # a new camera counts its frames from 1
        self._life_info = {}
        index = len(self.lives)
        self.life = DaemonLife([self.duration, self.seed, str(self.workdir), self.mcu.url, self.endpoint,
                                self.probe_every_s],
                               on_message=lambda msg: self._on_message(index, msg))
        self._life_rss: list[tuple[float, float]] = []
        self._life_t0 = time.monotonic()
        self._life_full_s: float | None = None    # when its bounded containers were all full (its warm-up)

    def _end_daemon(self, *, kill: bool) -> None:
        life, self.life = self.life, None
        if life is None:
            return
        if kill:
            life.kill()          # SIGKILL: no heartbeat, the link gone mid-sentence (the MCU stops the belt 400 ms on)
        else:
            life.end()
        info = dict(self._life_info)
        info.pop("bounded", None)
        info.update(killed=kill, exit_code=life.proc.returncode, bounded_full_s=self._life_full_s,
                    **life_rss(self._life_rss, warmup_s=self._life_full_s))
        self.lives.append(info)
        self._warm_rss.append(warm_samples(self._life_rss, self._life_full_s))

    # ---- injections ----

    def _inject(self, name: str, length: float) -> None:
        t0 = time.monotonic()
        span = length if length > 1.0 else length * self.duration
        if name == "line_noise":
            self.mcu.scenario.line_noise = 0.01
            self._sleep(span)
            self.mcu.scenario.line_noise = 0.0
            extra = {"corrupted": dict(self.mcu.corrupted)}
        elif name == "mcu_silent":
            self.mcu.kill_mcu()                  # s51 SIGKILLed; the plant coasts, the UART is dead
            self._sleep(span)
            self.mcu.revive_mcu()                # a fresh s51 (power-on)
            extra = {"note": "s51 killed (SIGKILL) and a fresh one booted"}
        elif name == "subscriber_stall":
            self.subscriber.stall(span)
            self._sleep(span)
            extra = {}
        elif name == "daemon_restart":
            self._end_daemon(kill=True)
            self._sleep(1.5)                     # the MCU's heartbeat failsafe stops the belt
            self._start_daemon()
            extra = {}
        elif name == "disk_full":
            life = self.life
            life.send("disk_full")          # the store's budget set to what it uses now
            self._sleep(span)
            if self.life is life:
                life.send("disk_ok")
            extra = {"max_mb": self._life_info.get("disk_full_mb")}
        else:
            raise ValueError(name)
        self.injected.append({"what": name, "at_s": round(t0 - self.t0, 1),
                              "for_s": round(time.monotonic() - t0, 1), **extra})

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._sample()
            time.sleep(min(0.25, max(0.0, end - time.monotonic())))

    def _sample(self) -> None:
        now = time.monotonic()
        if not self.belt_times or self.belt_times[-1][1] != self.mcu.plant.x:
            self.belt_times.append((now - self.t0, self.mcu.plant.x))
        if not self.rss_soak or now - self.t0 - self.rss_soak[-1][0] >= RSS_EVERY_S:
            self.rss_soak.append((now - self.t0, _rss_mib()))
            life = self.life
            if life is not None and life.proc.poll() is None:
                v = _rss_mib(life.proc.pid)
                if v:
                    self.rss.append((now - self.t0, v))
                    self._life_rss.append((now - self.t0, v))
            s51 = getattr(self.mcu, "_s51", None)
            if s51 is not None:
                self.rss_s51.append(_rss_mib(s51.proc.pid))

    # ---- the run ----

    def run(self) -> dict:
        from .hil import EmulatedMcu, ensure_firmware

        firmware = WRAP_FIRMWARE if WRAP_FIRMWARE.is_file() else ensure_firmware()
        if firmware != WRAP_FIRMWARE:
            self.not_injected.append({"what": "wraps", "why": "mcu/build/wrap/conveyor.ihx missing: run "
                                                              "`make -C mcu wrap`"})
        # paced to the wall clock: the station's own speed (the renderer keeps up at the demo's belt speed).
        # Off the wall clock the plant races ahead whenever no frame is rendered (a stopped belt, a dead MCU),
        # and the MCU's 400 ms heartbeat failsafe, in simulated time, trips between two wall-clock heartbeats
        self.mcu = EmulatedMcu(self.scene.scenario, firmware=firmware, realtime=True,
                               on_trigger=self._on_trigger)
        self.mcu.start()
        self.t0 = time.monotonic()
        try:
            self._start_daemon()
            self.subscriber = Subscriber(self.endpoint, "demo1")
            try:
                for name, at, length in PLAN:
                    at_s = at * self.duration
                    if name == "daemon_restart":
                        at_s = max(at_s, self.duration - RESTART_LAST_S)
                    self._sleep(max(0.0, self.t0 + at_s - time.monotonic()))
                    if name == "daemon_restart" and self.one_life:
                        self.not_injected.append({"what": name, "why": "--one-life: one daemon for the whole run"})
                        continue
                    self._inject(name, length)
                self._sleep(max(0.0, self.t0 + self.duration - time.monotonic()))
                # the end: the belt stopped (cmd/stop), what is on its way measured and sent
                self.life.send("stop")
                self._sleep(3.0)
                if self._life_info.get("stop_error"):   # a stop the MCU refused is a finding, not the end
                    self.not_injected.append({"what": "final stop", "why": self._life_info["stop_error"]})
                snap = self.mcu.snapshot()
                self._end_daemon(kill=False)
                self._sleep(1.0)
            finally:
                self.subscriber.close()
        finally:
            self.mcu.stop()
        return self._report(snap)

    def _report(self, snap: dict) -> dict:
        g = self.scene.geometry
        belt = snap["belt_mm"]
        # a part whose tail the belt stopped on within END_MARGIN_MM past the laser at the end is still on its way
        # (its window closes once the laser sees clear belt past it: the last daemon's journal keeps it for the
        # next start), so it is not yet one that passed: counted apart, beside the journal's entries
        tails = [f0 - p.length_mm + belt - g.laser_mm for f0, p in zip(self.scene.fronts0, self.scene.scenario.parts)]
        passed = [i for i, tail in enumerate(tails) if tail > END_MARGIN_MM]
        at_end = [i for i, tail in enumerate(tails) if 0.0 < tail <= END_MARGIN_MM]
        try:
            journal = json.loads((self.workdir / "soak.sqlite.journal.json").read_text()).get("entries") or []
        except (OSError, ValueError, AttributeError):
            journal = []
        past_diverter = [i for i, (f0, p) in enumerate(zip(self.scene.fronts0, self.scene.scenario.parts))
                         if f0 - p.length_mm + belt > g.diverter_mm]
        # the demo's defective parts: pressed far too thin (random_parts), failing the recipe's minimum height
        defective = [i for i in past_diverter if self.scene.scenario.parts[i].payload["height_mm"] < 3.0]
        store = self.workdir / "soak.sqlite"
        size = sum(p.stat().st_size for p in store.parent.glob(store.name + "*") if p.is_file())
        steady = [s for s in self.rss if s[0] >= 0.2 * self.duration]
        parts = self.scene.scenario.parts
        with self._lock:
            acc = account([s.y_mm for s in self.scene.specs], [p.length_mm for p in parts], passed, list(self.records),
                          list(self.count_map), 1.0 / self.scene.counts_per_mm, list(self.belt_times),
                          self.injected, past_diverter=past_diverter)
        return {
            "duration_s": round(time.monotonic() - self.t0, 1), "sim_s": round(snap["t"], 1),
            "belt_mm": round(belt, 1),
            "parts_passed": len(passed), "parts_on_the_way_at_end": len(at_end), "journal_entries_at_end": len(journal),
            "parts_measured": acc["measured"],
            "parts_not_measured": len(acc["not_measured"]), "parts_lost": len(acc["lost"]),
            "parts_duplicated": len(acc["duplicates"]), "records_on_no_part": len(acc["phantoms"]),
            "records": len(self.records),
            # (a killed life's count is its last report's, up to 2 s before the kill: `records` counts them all)
            "parts_published": sum(life.get("published", 0) for life in self.lives),
            "parts_delivered": len(self.subscriber.uids), "deliveries": self.subscriber.received,
            "duplicates": self.subscriber.duplicates,
            "rejects_due": acc["rejects_due"], "rejects_fired": snap["rejects"],
            "defective_past_diverter": len(defective),
            "faults_raised": sum(life["faults_raised"] for life in self.lives),
            "faults_cleared": sum(life["faults_cleared"] for life in self.lives),
            "mcu_resets": snap["resets"], "daemon_lives": len(self.lives),
            # the daemon's process (each life a fresh one): over the run after its first fifth, and per life
            "peak_rss_mib": round(max((v for _, v in self.rss), default=0.0), 1),
            "rss_slope_mib_per_h": round(_slope(steady), 1),
            # within each life (each a fresh process): after its first 30 s, and after its warm-up (None: the
            # life too short for one), and the longest life's curve
            "rss_slope_per_life_after_30s_mib_per_h": [life.get("rss_slope_after_30s_mib_per_h") for life in self.lives],
            # the warm-up measured in each life (its bounded containers all full; None: never), the slope after
            # it with its standard error (a slope within ~2 errors of 0 is ~0), and all lives' samples after
            # their warm-ups in one fit (each life its own level)
            "rss_warmup_s_per_life": [life.get("rss_warmup_s") for life in self.lives],
            "rss_slope_per_life_after_warmup_mib_per_h": [life.get("rss_slope_after_warmup_mib_per_h")
                                                          for life in self.lives],
            "rss_slope_per_life_after_warmup_se_mib_per_h": [(life.get("rss_after_warmup") or {}).get("se_mib_per_h")
                                                             for life in self.lives],
            "rss_slope_lives_pooled_after_warmup": rss_fit([w for w in self._warm_rss if len(w) >= 10]),
            **_longest_life(self.lives),
            "rss_mib_trace": [[round(t), round(v, 1)] for t, v in list(self.rss)[::max(1, len(self.rss) // 12)]],
            # the soak's own process (the plant, the MCU emulator's lock-step and logs, the oracle's maps)
            "peak_rss_soak_mib": round(max((v for _, v in self.rss_soak), default=0.0), 1),
            "rss_soak_slope_mib_per_h": round(_slope([x for x in self.rss_soak if x[0] >= 0.2 * self.duration]), 1),
            "peak_rss_s51_mib": round(max(self.rss_s51, default=0.0), 1),
            "store_bytes": size,
            "injected": self.injected, "not_injected": self.not_injected,
            "not_measured": acc["not_measured"], "lost": acc["lost"], "duplicated": acc["duplicates"],
            "on_no_part": acc["phantoms"],
            "lives": self.lives,
        }


def _jsonable(obj):
    return json.loads(json.dumps(obj, default=str))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m stripeline.sim.soak", description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=finite_float(10.0, 7 * 86400.0, "s"), default=600.0,
                   help="wall seconds, 10 s .. 7 days (default 600; hours: 3600*h)")
    p.add_argument("--seed", type=int_range(0, 10**9), default=1, help="the parts' random order")
    p.add_argument("--out", default=None, help="also write the JSON here")
    p.add_argument("--one-life", action="store_true", help="no daemon restart: one daemon life for the whole run")
    p.add_argument("--probe", metavar="JSONL", default=None,
                   help="each daemon reports what it holds (native memory, containers) every --probe-every s here")
    p.add_argument("--probe-every", type=finite_float(1.0, 3600.0, "s"), default=10.0,
                   help="seconds between probes, 1 .. 3600 (default 10)")
    p.add_argument("--subscriber", nargs=2, metavar=("ENDPOINT", "STATION"), help=argparse.SUPPRESS)
    p.add_argument("--daemon", metavar="JSON", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.daemon:
        return daemon_main(json.loads(args.daemon))
    if args.subscriber:
        return subscriber_main(*args.subscriber)
    workdir = Path(tempfile.mkdtemp(prefix="stripeline-soak-"))
    try:
        report = Soak(args.duration, seed=args.seed, workdir=workdir, one_life=args.one_life,
                      probe_every_s=args.probe_every if args.probe else 0.0,
                      probe_out=Path(args.probe) if args.probe else None).run()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

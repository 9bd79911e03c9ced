"""The parts on their way, on disk: what a daemon saw enter but had not finished, for the daemon after a kill."""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path

from .tracker import PartWindow

log = logging.getLogger(__name__)

RESUMED = "the daemon stopped (killed or crashed) while this part was on its way"
# belt travel between the journal's last write and the new daemon's first count: the write period, the MCU's
# 400 ms heartbeat failsafe, the belt's coast, a slow start; beyond it a journal entry is not matched by counts
MAX_TRAVEL_COUNTS = 1500
TYPICAL_TRAVEL_COUNTS = 200     # (the demo's belt, 240 counts/s, for the ~0.8 s a kill's failsafe takes to stop it)
ESTIMATE_MARGIN_COUNTS = 100    # how far an estimated place may be off (a window this near one cut is that part)


class Journal:
    """`path` (beside the store) holds the newest list of part windows the daemon has open or waiting (gate
    windows, a blocked gate, laser outlines not closed), its boot id and its newest count; written (tmp +
    rename) at most every EVERY_S and only when it changed, by the daemon's `edge-journal` thread.

    At a start, `resume` reads what a previous daemon left (then removes it) and hands back, as windows in
    this daemon's counts, the parts it had on their way that neither it finished (the store holds their
    record) nor this daemon will (the MCU's history gave it their entry edges): each is published as not
    measured (finish.py), never dropped. The two daemons' links count from different origins; the offset
    between them is the one that puts an entry both saw (same gate edges, same length in counts) on itself,
    else it is estimated from the newest counts, and such a part is not diverted (its place is not known)."""

    EVERY_S = 0.25

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._written: str | None = None
        self.resumed = 0          # parts a previous daemon had on their way, published as not measured
        self.resume_problem: str | None = None
        self.write_failing = False

    # ---- writing ----

    def write(self, boot_id: str, encoder: int, entries: list[dict], mcu: list[int] | None = None) -> None:
        """`mcu`: [the MCU's own u32 count, that count as this daemon's link counts it, the MCU's uptime ms]
        from one status: the next daemon's link maps the same u32 count to its own counts (same MCU life)."""
        text = json.dumps({"boot_id": boot_id, "encoder": int(encoder), "mcu": mcu, "entries": entries})
        if text == self._written:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, self.path)
            self._written = text
            self.write_failing = False
        except OSError as exc:   # a full disk must not stop the station: the journal is a help, not its record
            if not self.write_failing:
                log.warning("journal %s not written: %s (said once until it is written again)", self.path, exc)
            self.write_failing = True

    def clear(self) -> None:
        """A clean stop: nothing is on its way that the next daemon must account for."""
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass

    # ---- reading, at a start ----

    def take(self) -> dict | None:
        """What a previous daemon left, removed from disk; None if nothing (or it cannot be read: said)."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            self.resume_problem = f"{self.path}: unreadable ({exc})"
            return None
        self.clear()
        try:
            prev = json.loads(text)
            entries = [_entry(e) for e in prev["entries"]]
            mcu = prev.get("mcu")
            mcu = [int(v) for v in mcu] if isinstance(mcu, list) and len(mcu) == 3 else None
            prev = {"boot_id": str(prev["boot_id"]), "encoder": int(prev["encoder"]), "mcu": mcu, "entries": entries}
        except (ValueError, KeyError, TypeError) as exc:
            self.resume_problem = f"{self.path}: not a journal ({exc!r})"
            return None
        return prev

    def resume(self, prev: dict, *, boot_id: str, encoder: int, known: list[PartWindow],
               finished: list[dict], anchors: list[PartWindow] = (), link=None,
               laser_at: int | None = None) -> tuple[list[PartWindow], bool]:
        """The previous daemon's parts on their way that nobody measures, as windows in this daemon's counts
        (each `unseen`, with why in `review`), and whether their place is exact (an entry both saw). `encoder`
        is this daemon's newest count, `known` its own windows (from the MCU's history), `finished` the
        records the previous daemon stored (its counts), `anchors` the other entries of the MCU's history
        (parts past the laser already: they place the old entries, nobody measures them whole), `link` this
        daemon's MCU link (its `edge_count` of the MCU's u32 count the journal noted gives the offset exactly,
        while the MCU has not restarted since: its uptime has not gone back). `laser_at`: the count of this
        daemon's first frame (default `encoder`); the entry of a part whose end was not known reaches it."""
        if prev["boot_id"] == boot_id:
            return [], False
        entries = prev["entries"]
        done_in = {r.get("gate_in") for r in finished if r.get("gate_in") is not None}
        done_spans = [(r.get("encoder_start"), r.get("encoder_end")) for r in finished
                      if r.get("encoder_start") is not None and r.get("encoder_end") is not None]
        entries = [e for e in entries if e["gate_in"] is None or e["gate_in"] not in done_in]
        entries = [e for e in entries if not any(a <= e["end"] and b >= e["start"] for a, b in done_spans)]
        if not entries:
            return [], False
        estimate = encoder - prev["encoder"]       # minus the travel since the write (unknown, bounded)
        offset, exact = _link_offset(prev.get("mcu"), link)
        if not exact:
            offset, exact = _common_offset(entries, list(known) + list(anchors), estimate)
        if not exact:
            offset = estimate - TYPICAL_TRAVEL_COUNTS
        out = []
        for e in entries:
            start, end = e["start"] + offset, e["end"] + offset
            if any(w.start <= end and w.end >= start for w in known):
                continue                               # this daemon has its entry: it measures the part
            if e["gate_out"] is None:
                # an outline still open (or a gate still blocked) at the write: the part's end was not known; it
                # may reach past where this daemon's laser starts (the belt moved on; the old daemon saw more of
                # it). This daemon may see its tail from there as a laser-only part (its first high profile a few
                # frames in): the window reaches that far, so the tail's cut stands for it (windows.py), else the
                # part would get two records, measured and not measured
                end = max(end, (encoder if laser_at is None else laser_at) + ESTIMATE_MARGIN_COUNTS)
            gi = e["gate_in"] + offset if e["gate_in"] is not None else -1
            go = e["gate_out"] + offset if e["gate_out"] is not None else gi
            where = "" if exact else " (its place estimated: not diverted)"
            out.append(PartWindow(start, end, gi, go, review=f"{RESUMED} (run {prev['boot_id']}){where}",
                                  unseen=True, divert=exact))
        self.resumed += len(out)
        return out, exact


def _link_offset(noted: list[int] | None, link) -> tuple[int | None, bool]:
    """The offset from the MCU's own count, noted by the old daemon beside its link's count for it."""
    st = getattr(link, "start_status", None)
    if noted is None or st is None:
        return None, False
    raw, edge, uptime_ms = noted
    if st.uptime_ms < uptime_ms:
        return None, False             # the MCU restarted since (or its uptime wrapped): another life's counts
    return link.edge_count(raw) - edge, True


def _common_offset(entries: list[dict], known: list[PartWindow], estimate: int) -> tuple[int | None, bool]:
    """The offset (new counts minus old) that lays an entry both daemons saw on itself: the same gate edge,
    within the travel the belt can have made since the journal was written, and (both edges known) the same
    length to the count. A single such offset is exact; none or several, not."""
    full, single = set(), set()
    for e in entries:
        if e["gate_in"] is None:
            continue
        for w in known:
            d = w.gate_in - e["gate_in"]
            if not estimate - MAX_TRAVEL_COUNTS <= d <= estimate + 50:
                continue
            closed = w.gate_out > w.gate_in                  # (a gate still blocked has no length yet)
            if closed and e["gate_out"] is not None:
                if w.gate_out - w.gate_in == e["gate_out"] - e["gate_in"]:
                    full.add(d)
            else:
                single.add(d)
    for found in (full, single):
        if len(found) == 1:
            return found.pop(), True
    return None, False


def _entry(e: dict) -> dict:
    out = {k: (None if e.get(k) is None else int(e[k])) for k in ("start", "end", "gate_in", "gate_out")}
    if out["start"] is None or out["end"] is None:
        raise ValueError(f"journal entry without start/end: {e!r}")
    return out


def entries_of(windows) -> list[dict]:
    """The part windows a daemon has on their way (PartWindows' gate windows, a blocked gate, open outlines)."""
    with windows._lock:
        tracker = windows.tracker
        out = [{"start": w.start, "end": w.end, "gate_in": w.gate_in, "gate_out": w.gate_out}
               for w in tracker.waiting]
        if tracker.open_since is not None:
            a = tracker.open_since + tracker.gate_to_laser - windows.padding
            out.append({"start": a, "end": a + 2 * windows.padding, "gate_in": tracker.open_since, "gate_out": None})
        out += [{"start": o.first - windows.padding, "end": o.last + windows.padding, "gate_in": None,
                 "gate_out": None} for o in windows.outlines.open
                if not any(w["start"] <= o.last and w["end"] >= o.first for w in out)]
    return out


def run(journal: Journal, daemon, stop: threading.Event) -> None:
    """The `edge-journal` thread: first account for what a previous daemon left (once this one knows its
    count), then keep the journal of this one's parts on their way."""
    prev = journal.take()
    if journal.resume_problem:
        daemon.faults.add(f"journal: {journal.resume_problem}; parts a previous daemon had on their way are "
                          f"not accounted for")
    if prev is not None and prev["entries"]:
        end = time.monotonic() + 5.0
        while not daemon.belt.encoder and time.monotonic() < end and not stop.wait(0.02):
            pass
        encoder = daemon.belt.encoder      # (read before the frame's wait: it places an estimated entry)
        # and for this daemon's first frame (bounded): the part under the laser at the kill shows its tail from
        # that frame's count on, which the entry of a part whose end was not known must reach (resume)
        processor = getattr(daemon, "processor", None)
        end = time.monotonic() + 5.0
        while (processor is not None and getattr(processor, "last_encoder", 0) is None
               and time.monotonic() < end and not stop.wait(0.02)):
            pass
        seen = getattr(processor, "last_encoder", None)
        finished = [p.record for p in daemon.store.since(max(0, _last_seq(daemon.store) - 50))
                    if p.record.get("boot_id") == prev["boot_id"]]
        with daemon.windows._lock:
            tracker = daemon.windows.tracker
            known = list(tracker.waiting)
            if tracker.open_since is not None:       # a part in the gate now, from the MCU's history
                a = tracker.open_since + tracker.gate_to_laser - daemon.windows.padding
                known.append(PartWindow(a, a + 2 * daemon.windows.padding, tracker.open_since, tracker.open_since))
        windows, _ = journal.resume(prev, boot_id=daemon.store.boot_id, encoder=encoder, known=known,
                                    finished=finished, anchors=_history_entries(daemon.mcu),
                                    link=getattr(daemon.mcu, "link", None),
                                    laser_at=None if seen is None else max(seen, encoder))
        if windows:
            daemon.windows.add_ready(windows)
            daemon.faults.add(f"{len(windows)} part(s) a previous daemon had on their way when it stopped are "
                              f"published as not measured (counter parts_not_measured)")
    link = getattr(daemon.mcu, "link", None)
    while not stop.wait(Journal.EVERY_S):
        st = getattr(link, "last_status", None)
        mcu = [st.count, link.edge_count(st.count), st.uptime_ms] if st is not None else None
        journal.write(daemon.store.boot_id, daemon.belt.encoder, entries_of(daemon.windows), mcu)


def _history_entries(mcu) -> list[PartWindow]:
    """Gate A entries in the MCU's event history as the link found it (its counts), as windows of their edges."""
    history = getattr(getattr(mcu, "link", None), "start_history", None) or []
    out, blocked = [], None
    for e in history:
        if getattr(e, "gate", None) != "A":
            continue
        if e.blocked:
            if blocked is not None:
                out.append(PartWindow(blocked, blocked, blocked, blocked))
            blocked = int(e.count)
        elif blocked is not None:
            out.append(PartWindow(blocked, int(e.count), blocked, int(e.count)))
            blocked = None
    if blocked is not None:
        out.append(PartWindow(blocked, blocked, blocked, blocked))
    return out


def _last_seq(store) -> int:
    last = store.last(with_heightmap=False)
    return last.seq if last is not None else 0

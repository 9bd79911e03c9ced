"""A failing part's reject goes to the MCU on its own thread (finish.RejectSender, issue 16): the part is stored
and published while the MCU has not answered yet, every reject is sent once, in order, with its count; a full
hand-over queue sends on the caller's thread (counted), a failing command is a fault and the next still go out,
and the thread ends when idle and comes back with the next reject."""

import threading
import time

import numpy as np

from stripeline.edge.daemon.faults import Faults
from stripeline.edge.daemon.finish import PartFinisher, RejectSender
from stripeline.edge.daemon.health import Belt, Counters
from stripeline.edge.daemon.tracker import PartWindow
from stripeline.edge.store import PartStore


class FailingPart:
    """Pipeline stand-in whose cut finds one failing part centred in its window."""
    def cut(self, start, end):
        return [({"class": "tall", "decision": "fail", "max_height_mm": 9.0, "centre_count": (start + end) // 2},
                 np.ones((3, 3), np.float32), {"pitch_mm": [1, 1]})]


class SlowMcu:
    """An MCU whose reject commands are answered only when `answer` is set (a slow UART round trip)."""
    def __init__(self, fail_on=()):
        self.answer = threading.Event()
        self.sent = []
        self.threads = set()
        self.begun = []
        self.fail_on = set(fail_on)

    def schedule_reject(self, count):
        self.threads.add(threading.current_thread().name)
        self.begun.append(count)
        assert self.answer.wait(10)
        if count in self.fail_on:
            raise RuntimeError("link bug")
        self.sent.append(count)


def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_parts_are_published_without_waiting_for_the_mcu_and_rejects_go_in_order():
    mcu, faults, counters = SlowMcu(), Faults(), Counters()
    published = []
    begun_at_store = []

    class Store(PartStore):
        def add(self, *a, **k):
            begun_at_store.append(len(mcu.begun))      # commands the MCU had begun when the part was stored
            return super().add(*a, **k)
    store = Store(":memory:", "r1")
    finisher = PartFinisher(FailingPart(), store, None, mcu, 400, counters, faults, Belt(1.0),
                            on_part=lambda r: published.append(r.record["reject_at"]), reject_async=True)
    for i in range(5):
        finisher.finish(PartWindow(100 * i, 100 * i + 50, 100 * i, 100 * i + 50), None)
        if i == 0:
            # handed over and begun on the MCU before the part was stored (its bytes on their way, as before)
            assert mcu.threads == {"edge-rejects"} and published == [425] and begun_at_store == [1]
    # all five stored and published while the MCU has not answered one command
    expected = [100 * i + 25 + 400 for i in range(5)]
    assert published == expected and mcu.sent == [] and finisher.rejects.pending() == 5
    assert counters.rejects_scheduled == 5 and [p["reject_at"] for p in map(lambda p: p.record, store.pending())] \
        == expected
    mcu.answer.set()
    assert finisher.flush_rejects(10)
    assert mcu.sent == expected and mcu.threads == {"edge-rejects"} and not list(faults)
    store.close()


def test_the_default_still_sends_on_the_callers_thread():
    mcu = SlowMcu()
    mcu.answer.set()
    finisher = PartFinisher(FailingPart(), PartStore(":memory:", "r2"), None, mcu, 400, Counters(), Faults(),
                            Belt(1.0))
    finisher.finish(PartWindow(0, 50, 0, 50), None)
    assert finisher.rejects is None and mcu.sent == [425] and mcu.threads == {threading.current_thread().name}
    assert finisher.flush_rejects(0.1)


def test_a_full_hand_over_sends_inline_and_a_failing_command_is_a_fault():
    mcu, faults = SlowMcu(fail_on={2}), Faults()
    sender = RejectSender(mcu, faults, keep=3)
    for count in range(1, 4):
        sender.send(count)
    # the thread holds 1 (waiting for its answer), 2 and 3 wait: the queue has room for one more
    assert wait_for(lambda: "edge-rejects" in mcu.threads)
    sender.send(4)
    caller = threading.Thread(target=sender.send, args=(5,), name="caller")
    caller.start()
    time.sleep(0.1)
    mcu.answer.set()
    caller.join(10)
    assert sender.flush(10)
    assert sender.inline == 1 and "caller" in mcu.threads
    assert sorted(mcu.sent) == [1, 3, 4, 5] and [c for c in mcu.sent if c != 5] == [1, 3, 4]
    assert any("reject at count 2 not sent" in t and "link bug" in t for t in faults)
    assert sender.sent == 4     # the thread's four (2 failed but was handled), the inline one is not its


def test_the_thread_ends_when_idle_and_comes_back(monkeypatch):
    monkeypatch.setattr(RejectSender, "IDLE_S", 0.05)
    mcu = SlowMcu()
    mcu.answer.set()
    sender = RejectSender(mcu, Faults())
    sender.send(10)
    assert sender.flush(5) and wait_for(lambda: sender._thread is None, 5)
    assert not any(t.name == "edge-rejects" for t in threading.enumerate() if t.is_alive()) or \
        wait_for(lambda: not any(t.name == "edge-rejects" for t in threading.enumerate()), 5)
    sender.send(11)
    assert sender.flush(5) and mcu.sent == [10, 11]

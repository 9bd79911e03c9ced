"""The daemon adapter's event side: held until a daemon attaches (bounded, counted), then turned into its calls."""

from stripeline.edge.daemon.link_adapter import DaemonEvents
from stripeline.edge.link import FaultEvent, GateEdge, LostEvent, TriggerPulse


class RecordingDaemon:
    def __init__(self):
        self.calls = []

    def on_trigger(self, number, encoder):
        self.calls.append(("trigger", number, encoder))

    def on_gate(self, blocked, count):
        self.calls.append(("gate", blocked, count))

    def on_fault(self, text):
        self.calls.append(("fault", text))


def test_events_before_attach_are_held_then_delivered_in_order():
    events = DaemonEvents()
    events(GateEdge("A", True, 100, 5, 1))
    events(GateEdge("B", True, 150, 6, 2))          # the exit gate only confirms: no window call
    events(TriggerPulse(1, 1, 120))
    d = RecordingDaemon()
    events.attach(d)
    events(FaultEvent(2, "jam", 200, 9))
    events(LostEvent("trigger", 7))                  # a lost trigger is counted, not shown as a fault
    events(LostEvent("event", 3))
    assert d.calls[:2] == [("gate", True, 100), ("trigger", 1, 120)]
    assert d.calls[2] == ("fault", "MCU fault: jam (code 2) at count 200")
    assert len(d.calls) == 4 and "seq 3" in d.calls[3][1]
    assert events.lost == {"event": 1, "trigger": 1}
    events.detach()
    events(TriggerPulse(2, 2, 140))
    assert len(d.calls) == 4                         # nothing goes to a detached daemon


def test_what_is_held_is_bounded_and_the_overflow_counted():
    events = DaemonEvents()
    for i in range(DaemonEvents.HELD_MAX + 3):
        events(TriggerPulse(i + 1, i + 1, 10 * i))
    d = RecordingDaemon()
    events.attach(d)
    assert events.held_dropped == 3
    assert d.calls[0][0] == "fault" and "3 MCU events were dropped" in d.calls[0][1]   # said, not silent
    assert len(d.calls) == DaemonEvents.HELD_MAX + 1 and d.calls[1] == ("trigger", 4, 30)


def test_events_arriving_while_attaching_come_after_the_held_ones():
    import threading
    import time

    events = DaemonEvents()
    for i in range(50):
        events(TriggerPulse(i + 1, i + 1, i))

    class Slow(RecordingDaemon):
        def on_trigger(self, number, encoder):
            time.sleep(0.002)                    # a daemon busy while the link goes on
            super().on_trigger(number, encoder)

    d = Slow()

    def live():
        for i in range(50, 100):
            events(TriggerPulse(i + 1, i + 1, i))

    t = threading.Thread(target=live)
    attach = threading.Thread(target=events.attach, args=(d,))
    attach.start()
    time.sleep(0.01)
    t.start()
    t.join()
    attach.join()
    assert [c[1] for c in d.calls] == list(range(1, 101))

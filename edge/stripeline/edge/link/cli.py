"""`stripeline mcu ...`: talk to the conveyor MCU (a real port or the emulated one) from the shell.

The simulators add `mcu emulate` (the real firmware in s51 under the conveyor plant) to the same word."""

from __future__ import annotations

import dataclasses
import json
import time

from stripeline.proto.argtypes import finite_float, int_range
from stripeline.proto.cli import command_group
from stripeline.proto.cliconv import add_json, renamed
from stripeline.proto.uart.constants import CAPTURE_MAX, TRIGGER_MAX, fault_names

from .driver import McuLink
from .events import CaptureEvent, CaptureMissed, FaultEvent, GateEdge, LinkFault, McuReset, TriggerPulse


def mcu_actions(subparsers):
    """The sub-parsers of `stripeline mcu`, shared with the simulators' `emulate` action."""
    parser_made = "mcu" in subparsers.choices
    actions = command_group(subparsers, "mcu", dest="mcu_cmd", help="talk to the conveyor MCU over its serial link")
    if not parser_made:
        _link_flags(subparsers.choices["mcu"])
    return actions


def _link_flags(p) -> None:
    p.add_argument("-e", "--connect", default="/dev/ttyUSB0",
                   help="serial URL (pyserial serial_for_url): /dev/ttyUSB0, the emulator's pty, rfc2217://...")
    p.add_argument("-l", "--listen", default=None, help="not used: the MCU link is a client (kept for uniformity)")
    p.add_argument("-m", "--mode", default="client", choices=["client"], help="link mode (client only)")


def register(subparsers) -> None:
    sub = mcu_actions(subparsers)
    add_json(sub.add_parser("hello", help="print the firmware banner, versions and build options"), "the hello frame")
    add_json(sub.add_parser("status", help="print one status frame"), "the status frame (and its faults by name)")
    m = sub.add_parser("motor", help="motor on (soft start to DUTY) or off")
    m.add_argument("state", choices=["on", "off"])
    m.add_argument("--duty", type=int_range(0, 255), default=255, help="PWM duty 0..255 (default 255)")
    t = sub.add_parser("trigger", help="camera trigger every N encoder counts (0 = off)")
    t.add_argument("n", type=int_range(0, TRIGGER_MAX, "counts"))
    what = "fire the colour head D encoder counts after each part's centre passes gate A (0 = off)"
    c = sub.add_parser("capture", help=what, description=what + "; the MCU keeps it until it resets")
    c.add_argument("distance", type=int_range(0, CAPTURE_MAX, "counts"),
                   help=f"gate A to the colour head in encoder counts, 0..{CAPTURE_MAX}")
    r = sub.add_parser("reject", help="pulse the reject output at encoder count C")
    r.add_argument("count", type=int_range(0, 2**62, "counts"))
    sub.add_parser("clear", help="clear latched faults")
    w = sub.add_parser("watch", help="print events (gate edges, triggers, colour captures, faults) while heartbeating")
    renamed(w, "--duration", "--seconds", dest="seconds", type=finite_float(0, 1e7, "s", lo_open=True), default=10.0,
            help="how long to watch, s (default 10)")
    for action in sub.choices.values():
        action.set_defaults(func=run)


def _print_status(st):
    print(f"uptime {st.uptime_ms} ms  count {st.count}  speed {st.speed_cps:.1f} counts/s  "
          f"motor {'on' if st.motor_on else 'off'} duty {st.duty_now}/{st.duty_target}  "
          f"gates A {'clear' if st.gate_a_clear else 'BLOCKED'} B {'clear' if st.gate_b_clear else 'BLOCKED'}")
    print(f"faults {', '.join(fault_names(st.faults)) or 'none'} (0x{st.faults:02x})  trigger every {st.trigger_n} (fired {st.trigger_k})  rejects pending "
          f"{st.rejects_pending} fired {st.rejects_fired}  errors: crc {st.crc_errors} framing "
          f"{st.framing_errors} overrun {st.overruns} dropped events {st.dropped_events}")


def run(args) -> int:
    link = McuLink(args.connect, auto_heartbeat=args.mcu_cmd in ("watch", "motor"))
    with link:
        c = args.mcu_cmd
        if getattr(args, "json", False) and c in ("hello", "status"):
            frame = link.hello_info if c == "hello" else link.status()
            out = dataclasses.asdict(frame)
            if c == "status":
                out["fault_names"] = fault_names(frame.faults)
            print(json.dumps(out, default=str))
        elif c == "hello":
            h = link.hello_info
            print(f"{h.banner} firmware {h.fw_version[0]}.{h.fw_version[1]} protocol {h.proto_version}; "
                  f"{h.clock_khz} kHz clock, tick {h.tick_hz} Hz, debounce {h.debounce_ticks} ticks, "
                  f"heartbeat timeout {h.hb_timeout_ms} ms, speed window {h.speed_window_ms} ms, "
                  f"{h.event_slots} event slots, {h.reject_slots} reject slots")
        elif c == "status":
            _print_status(link.status())
        elif c == "motor":
            link.motor(args.state == "on", args.duty)
            print(f"motor {args.state}" + (" (the MCU stops it again 400 ms after this command exits: "
                                            "use `watch` to keep it running)" if args.state == "on" else ""))
        elif c == "trigger":
            link.set_trigger(args.n)
            print(f"trigger every {args.n} counts")
        elif c == "capture":
            link.set_capture_distance(args.distance)
            print(f"colour head {args.distance} counts past gate A" if args.distance else "colour head off")
        elif c == "reject":
            link.schedule_reject(args.count)
            print(f"reject scheduled at count {args.count}")
        elif c == "clear":
            link.clear_faults()
            print("faults cleared")
        elif c == "watch":
            end = time.monotonic() + args.seconds
            while time.monotonic() < end:
                try:
                    ev = link.events.get(timeout=0.2)
                except Exception:
                    continue
                if isinstance(ev, GateEdge):
                    print(f"gate {ev.gate} {'blocked' if ev.blocked else 'clear'} at count {ev.count} ({ev.ms} ms)")
                elif isinstance(ev, TriggerPulse):
                    print(f"trigger {ev.index} at count {ev.count}")
                elif isinstance(ev, CaptureEvent):
                    print(f"colour capture at count {ev.count} (part centre at gate A {ev.entry_centre})")
                elif isinstance(ev, CaptureMissed):
                    print(f"colour capture MISSED ({ev.reason}) due at count {ev.count}")
                elif isinstance(ev, FaultEvent):
                    print(f"FAULT {ev.code} ({ev.name}) at count {ev.count}")
                elif isinstance(ev, McuReset):
                    print("MCU reset detected; settings restored")
                elif isinstance(ev, LinkFault):
                    print(f"LINK {ev.key}{'' if ev.active else ' cleared'}: {ev.text}")
                else:
                    print(ev)
    return 0

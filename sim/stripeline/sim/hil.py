"""Emulated conveyor station: the real firmware in s51, lock-stepped with the Python plant, its UART on a pty."""

from __future__ import annotations

import errno
import fcntl
import hashlib
import os
import random
import select
import shutil
import struct
import subprocess
import tempfile
import termios
import threading
import time
import tty
from collections import deque
from pathlib import Path

from stripeline.proto.errors import StripelineError
from . import firmware as packaged_firmware
from .plant import Plant, Scenario

# The firmware image ships as package data: `make -C mcu` builds it and copies it here (gitignored), with its
# sources' sums, so an installed package runs the firmware it was built with and a checkout refuses a stale copy
# (sim/firmware). STRIPELINE_FIRMWARE or a path overrides it.
PACKAGED_FIRMWARE = packaged_firmware.image_path()
FIRMWARE_ENV = "STRIPELINE_FIRMWARE"
XTAL_HZ = 11_059_200

# output pins (P1, active low) and the VCD ids the plant writes on (P3 inputs, P2.7 beat)
P1_BITS = {"en": 0, "pwm": 1, "trig": 2, "reject": 3, "led": 4, "capture": 5}
# u: s51's serconf_check_often bit of UART 0. Polling the UART's input file every serial tick costs s51 two
# thirds of its time (a select() each), so the plant turns it on, in the VCD timeline, only for the quanta
# in which a host byte waits in the FIFO: exact and deterministic, and s51 runs ~3x faster the rest of the time
VCD_IN_VARS = [("e", "pin3.4"), ("a", "pin3.2"), ("b", "pin3.3"), ("h", "pin2.7"), ("u", "uart_0_cfg[1].0")]
PIN_IDS = {"enc": "e", "A": "a", "B": "b"}
BYTE_SLOT_S = 0.0003                       # host -> MCU byte pacing (see protocol.md)


class HilError(StripelineError):
    """The emulated MCU could not start or stopped answering; the message says what to check."""


def ensure_firmware(path: Path | str | None = None) -> Path:
    """The firmware image to run: `path`, else $STRIPELINE_FIRMWARE, else the one packaged with the simulators."""
    if path:
        fw, said = Path(path), "the firmware path given"
    elif os.environ.get(FIRMWARE_ENV):
        fw, said = Path(os.environ[FIRMWARE_ENV]), f"${FIRMWARE_ENV}"
    else:
        fw, said = PACKAGED_FIRMWARE, "the simulators' package"
    if not fw.is_file():
        raise HilError(f"no firmware image at {fw} ({said}): build it with `make -C mcu` in the stripeline "
                       f"checkout (it copies mcu/build/conveyor.ihx into the simulators' package), or point "
                       f"{FIRMWARE_ENV} at a conveyor.ihx")
    if fw == PACKAGED_FIRMWARE and (problem := packaged_firmware.stale(fw)):
        raise HilError(problem)
    return fw


def _die_with_parent():
    """In the child: get SIGTERM when the Python process dies, so no s51 is left parked on a FIFO."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, 15)   # PR_SET_PDEATHSIG, SIGTERM
    except OSError:
        pass


def _ps(t: float) -> int:
    return int(round(t * 1e12))


class _S51:
    """One s51 process with its four FIFOs; a reset is a new instance (power cycle)."""

    def __init__(self, workdir: Path, firmware: Path, tag: int):
        self.dir = workdir / f"run{tag}"
        self.dir.mkdir(parents=True, exist_ok=True)
        names = ("uart_in", "uart_out", "p2s.vcd", "s2p.vcd")
        self.paths = {n: self.dir / n for n in names}
        for p in self.paths.values():
            os.mkfifo(p)
        # open every FIFO before s51 starts, so neither side blocks (readers non-blocking,
        # writers O_RDWR); keeping the writers open stops s51 from seeing EOF
        self.uart_out = os.open(self.paths["uart_out"], os.O_RDONLY | os.O_NONBLOCK)
        self.vcd_out = os.open(self.paths["s2p.vcd"], os.O_RDONLY | os.O_NONBLOCK)
        self.uart_in = os.open(self.paths["uart_in"], os.O_RDWR | os.O_NONBLOCK)
        self.vcd_in = os.open(self.paths["p2s.vcd"], os.O_RDWR)
        header = ["$timescale 1ps $end", "$scope module plant $end"]
        header += [f"$var wire 1 {i} {n} $end" for i, n in VCD_IN_VARS]
        header += ["$upscope $end", "$enddefinitions $end", "#0", "0e", "1a", "1b", "0h", "0u", ""]
        os.write(self.vcd_in, "\n".join(header).encode())
        cmd = [
            "set hw vcd[0] new 1",
            f'set hw vcd[1] output "{self.paths["s2p.vcd"]}"',
            "set hw vcd[1] add port_2_cfg 1 7 7",
        ] + [f"set hw vcd[1] add port_1_cfg 2 {b} {b}" for b in sorted(P1_BITS.values())] + [
            "set hw vcd[1] start",
            f'set hw vcd[0] input "{self.paths["p2s.vcd"]}"',
            "set hw vcd[0] start",
        ]
        (self.dir / "init.cmd").write_text("\n".join(cmd) + "\n")
        self.proc = subprocess.Popen(
            ["s51", "-t", "C51", "-b", "-X", f"{XTAL_HZ}", "-C", str(self.dir / "init.cmd"),
             "-S", f"in={self.paths['uart_in']},out={self.paths['uart_out']}", str(firmware)],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=self.dir,
            # its own process group: a Ctrl-C on the terminal (the foreground group's) reaches the station, which
            # then stops the belt and closes s51 itself, instead of killing the MCU under a running daemon. Not a
            # session of its own: a session is its own scheduling group (autogroup), which took an equal share of
            # the CPU with the whole station's, whatever the daemon's nice values (issue 16: the processing
            # thread at -10 waited 3 ms a cut on the run queue behind s51)
            preexec_fn=_die_with_parent, process_group=0)
        # `run` from the console: in a -C file s51 0.6.4 advances time without the CPU
        # running; the console pipe stays open (EOF would end the session)
        self.proc.stdin.write(b"run\n")
        self.proc.stdin.flush()

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
        for fd in (self.vcd_in, self.uart_in, self.uart_out, self.vcd_out):
            try:
                os.close(fd)
            except OSError:
                pass
        try:
            self.proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdin:
            self.proc.stdin.close()


class _VcdReader:
    """Parses s51's output VCD incrementally; s51 reports every write, so unchanged values repeat."""

    def __init__(self):
        self.buf = b""
        self.ids = {}
        self.in_header = True
        self.t_ps = 0

    def feed(self, data: bytes):
        self.buf += data
        *lines, self.buf = self.buf.split(b"\n")
        out = []
        for raw in lines:
            line = raw.decode("ascii", "replace").strip()
            if not line:
                continue
            if self.in_header:
                if line.startswith("$var"):
                    f = line.split()
                    self.ids[f[3]] = f[4]
                elif line.startswith("$enddefinitions"):
                    self.in_header = False
                continue
            if line[0] == "#":
                self.t_ps = int(line[1:])
            elif line[0] in "01" and len(line) > 1:
                out.append((self.t_ps, self.ids.get(line[1:], line[1:]), int(line[0])))
        return out


class EmulatedMcu:
    """The conveyor controller as the edge sees it: `url` is a pty for serial_for_url.

    A background thread advances plant and firmware together, one quantum at a time. The
    plant's state is read with `snapshot()`; `on_trigger(index, count, belt_mm)` is called
    on each camera trigger pulse, `on_capture(record)` on each colour-head pulse (a plant.CaptureRecord: the
    part it caught and where its true centre was), both on the lock-step thread (keep them short);
    `plant.triggers` / `plant.rejects` / `plant.captures` record the newest `keep` pulses
    (`plant.pulses` counts them all), `drive_log` the newest `keep` quanta.
    `realtime=True` paces simulated time to the wall clock (the demo); otherwise it runs
    as fast as s51 allows.
    """

    # plant time per lock-step round trip: 2 ms halves the context switches but measured within the noise of
    # this shared machine (bench_hil prints both), and the host would see the MCU's bytes up to 2 ms later
    QUANTUM_S = 0.001

    def __init__(self, scenario: Scenario | None = None, *, firmware=None, quantum_s: float = QUANTUM_S,
                 realtime: bool = False, on_trigger=None, on_capture=None, workdir=None, host_script=None,
                 duration_s: float | None = None, poll_uart: str = "waiting", keep: int = 20_000):
        if shutil.which("s51") is None:
            raise HilError("s51 is not installed: run `make setup` (Debian package sdcc-ucsim)")
        self.scenario = scenario or Scenario()
        self.firmware = ensure_firmware(firmware)
        self.quantum = quantum_s
        if poll_uart not in ("waiting", "always"):
            raise ValueError(f"poll_uart must be 'waiting' or 'always', got {poll_uart!r}")
        self.poll_always = poll_uart == "always"   # the earlier method (3x slower s51), for the bench's baseline
        self.realtime = realtime
        self.duration = duration_s           # stop advancing here (a run of fixed length)
        self.on_trigger = on_trigger
        self.on_capture = on_capture
        self.plant = Plant(self.scenario, keep=keep)
        self._own_dir = workdir is None
        self.workdir = Path(workdir or tempfile.mkdtemp(prefix="stripeline-hil-"))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        self._error = None
        self._rng = random.Random(self.scenario.seed * 7919 + 1)
        self._resets = sorted(self.scenario.reset_at_s)
        self.resets_done = 0
        self.t = 0.0                       # plant (simulated) time, s
        self._base = 0.0                   # plant time at which the current s51 started
        self._levels = {name: 1 for name in P1_BITS}   # active-low outputs, idle high
        self._drive = 0.0
        # determinism: pin events with their times, bytes to the MCU with theirs, and the
        # MCU's byte stream (when a read picks its bytes up does not matter)
        self.trace = hashlib.sha256()
        self._trace_out = hashlib.sha256()
        self.uart_to_host = bytearray() if host_script is not None else None
        self._script = sorted(host_script or [], key=lambda e: e[0])   # [(t, bytes)] instead of the pty
        self.corrupted = {"to_mcu": 0, "to_host": 0}
        self.bytes_moved = {"to_mcu": 0, "to_host": 0}
        self.drive_log = deque(maxlen=keep)   # (t, drive, motor enabled), the newest `keep` quanta
        self._to_mcu = bytearray()         # host bytes not yet on the MCU's line
        self.master = self.url = None
        if host_script is None:
            self.master, slave = os.openpty()
            tty.setraw(slave)
            attrs = termios.tcgetattr(slave)
            attrs[3] &= ~termios.ECHO
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            self.url = os.ttyname(slave)
            self._slave = slave            # held open so the pty survives driver reconnects
            fl = fcntl.fcntl(self.master, fcntl.F_GETFL)
            fcntl.fcntl(self.master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
        self._s51 = None
        self._tag = 0
        self._kill = False                 # kill_mcu asked: s51 goes at the next quantum

    # ---- life cycle ----
    def start(self):
        self._boot()
        self._thread = threading.Thread(target=self._run, name="hil-lockstep", daemon=True)
        self._thread.start()
        return self

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def stop(self):
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=10)
        if self._s51:
            self._s51.close()
            self._s51 = None
        if self.master is not None:
            os.close(self.master)
            os.close(self._slave)
            self.master = None
        if self._own_dir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def _boot(self):
        if self._s51:
            self._s51.close()
        self._tag += 1
        self._base = self.t
        self._vcd = _VcdReader()
        self._pending = []
        self._hb = 0
        self._polling = False          # UART input polled (check_often): only while a host byte waits
        self._byte_sent = False        # a host byte went into the FIFO at the end of the last quantum
        self._levels = {name: 1 for name in P1_BITS}
        self._s51 = _S51(self.workdir, self.firmware, self._tag)

    # ---- observers ----
    def snapshot(self) -> dict:
        """Thread-safe copy of the plant: time, belt travel, encoder count, speed, parts."""
        with self._lock:
            p = self.plant
            return {
                "t": self.t, "belt_mm": p.x, "speed_mm_s": getattr(p, "_v_now", 0.0), "count": p.count,
                "counts_per_mm": p.cpm, "gate_a_mm": self.scenario.gate_a_mm,
                "gate_b_mm": self.scenario.gate_b_mm, "colour_head_mm": self.scenario.colour_head_mm,
                "gates_blocked": dict(p.gate_blocked),
                "motor_on": self._levels["en"] == 0, "drive": self._drive,
                "parts": [{"index": i, "front_mm": f, "length_mm": length, "payload": pl}
                          for i, f, length, pl in p.parts_now()],
                "triggers": p.pulses["trigger"], "rejects": p.pulses["reject"], "captures": p.pulses["capture"],
                "resets": self.resets_done,
            }

    def wait_until(self, t_sim: float, timeout: float = 120.0):
        """Block until the simulation has reached t_sim seconds (raises if it died)."""
        deadline = time.monotonic() + timeout
        while self.t < t_sim:
            if self._error:
                raise self._error
            if not self._thread or not self._thread.is_alive():
                raise HilError("the lock-step thread is not running")
            if time.monotonic() > deadline:
                raise HilError(f"simulation stuck at t={self.t:.3f}s (s51 not answering?)")
            time.sleep(0.002)

    @property
    def trace_hash(self) -> str:
        return hashlib.sha256(self.trace.digest() + self._trace_out.digest()).hexdigest()

    def inject_reset(self):
        """Reset the MCU at the next quantum (as a power glitch would)."""
        with self._lock:
            self._resets.insert(0, self.t)

    def kill_mcu(self):
        """SIGKILL s51 at the next quantum (as `kill -9` would). The plant runs on with the motor undriven
        (the belt coasts to a stop), nothing answers on the UART (host bytes are dropped), and the lock-step
        goes on without an error until `revive_mcu`."""
        with self._lock:
            self._kill = True

    def revive_mcu(self):
        """Power the MCU on again at the next quantum: a fresh s51 (uptime 0, counts 0), counted in
        `resets_done` like a reset."""
        with self._lock:
            self._kill = False
            self._resets.insert(0, self.t)

    @property
    def mcu_alive(self) -> bool:
        return self._s51 is not None

    # ---- lock-step ----
    def _run(self):
        try:
            while not self._stop.is_set():
                if self.duration is not None and self.t >= self.duration - 1e-9:
                    self._stop.wait(0.01)      # parked: the run is over, the state stays readable
                    continue
                self._quantum()
        except Exception as exc:  # surfaced to callers by wait_until
            self._error = exc if isinstance(exc, StripelineError) else HilError(f"lock-step failed: {exc!r}")

    def _quantum(self):
        # while host bytes wait, advance in byte slots: one byte per BYTE_SLOT_S, as a
        # paced line delivers them (SBUF holds one byte; see protocol.md, flow control)
        q = BYTE_SLOT_S if self._to_mcu else self.quantum
        if self._kill and self._s51 is not None:
            self._s51.proc.kill()
            self._s51.close()
            self._s51 = None
            self._levels = {name: 1 for name in P1_BITS}
            self._drive = 0.0
        if self._s51 is None and not (self._resets and self._resets[0] <= self.t):
            self._dead_quantum(self.quantum)
            return
        if self._resets and self._resets[0] <= self.t:
            with self._lock:
                self._resets.pop(0)
                self.resets_done += 1
            self._boot()
        t0 = self.t
        with self._lock:
            events = self.plant.step(q, self._drive)
        t1 = t0 + q
        s = self._s51
        lines = []
        waiting = self.poll_always or self._byte_sent or self._fifo_bytes() > 0
        if waiting != self._polling:
            # without polling s51 would take the byte ~10^6 instructions late; with it always on, it runs 3x slower
            self._polling = waiting
            lines.append(f"#{_ps(t0 - self._base)}\n{int(self._polling)}u\n")
        self._byte_sent = False
        for te, pin, level in events:
            lines.append(f"#{_ps(te - self._base)}\n{level}{PIN_IDS[pin]}\n")
        self._hb ^= 1
        target = _ps(t1 - self._base)
        lines.append(f"#{target}\n{self._hb}h\n")
        data = "".join(lines).encode()
        self.trace.update(data)
        view = memoryview(data)
        while view:
            n = os.write(s.vcd_in, view)
            view = view[n:]
        self._pending += self._read_until_beat(target)
        # a quantum's outputs are those stamped before its beat, however the reads split them
        # (s51 may report a write at the beat's own time after the beat): deterministic
        changes = [c for c in self._pending if c[0] < target]
        self._pending = [c for c in self._pending if c[0] >= target]
        self._apply_outputs(changes, t0, t1)
        self._uart_exchange(t1)
        with self._lock:
            self.t = t1
        self._pace(t1)

    def _fifo_bytes(self) -> int:
        """Host bytes s51 has not taken from its UART input FIFO yet (it is parked at the beat: exact)."""
        return struct.unpack("i", fcntl.ioctl(self._s51.uart_in, termios.FIONREAD, b"\0\0\0\0"))[0]

    def _dead_quantum(self, q: float):
        """No MCU: the plant alone, motor undriven; what the host sends is lost, as on a dead line."""
        with self._lock:
            self.plant.step(q, 0.0)
            self.t += q
        self.drive_log.append((self.t, 0.0, False))
        self._to_mcu.clear()
        if self.master is not None:
            try:
                os.read(self.master, 4096)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EIO):
                    raise
        self._pace(self.t)

    def _pace(self, t1: float):
        if self.realtime:
            if not hasattr(self, "_wall0"):
                self._wall0 = time.monotonic() - t1
            lag = (self._wall0 + t1) - time.monotonic()
            if lag > 0:
                time.sleep(lag)

    def _read_until_beat(self, target_ps: int):
        s = self._s51
        out = []
        deadline = time.monotonic() + 10.0
        while True:
            r, _, _ = select.select([s.vcd_out], [], [], 0.5)
            if r:
                try:
                    data = os.read(s.vcd_out, 65536)
                except BlockingIOError:
                    data = b""
                beat = False
                for t_ps, name, val in self._vcd.feed(data):
                    if name == "pin2.7":
                        beat = beat or (val == self._hb and t_ps >= target_ps)
                        continue
                    out.append((t_ps, name, val))
                if beat:
                    return out
            if s.proc.poll() is not None:
                raise HilError(f"s51 exited with code {s.proc.returncode} (firmware {self.firmware})")
            if time.monotonic() > deadline:
                raise HilError("s51 did not reach the next lock-step beat within 10 s")

    def _apply_outputs(self, changes, t0: float, t1: float):
        """Pin writes -> PWM-averaged drive, trigger, reject and colour-head pulses (falling edges: active low)."""
        lv = self._levels
        driven = 0.0
        t_prev = t0
        on_now = lv["en"] == 0 and lv["pwm"] == 0
        for t_ps, name, val in changes:
            if not name.startswith("port1_value."):
                continue
            bit = int(name.rsplit(".", 1)[1])
            pin = next(k for k, b in P1_BITS.items() if b == bit)
            if lv[pin] == val:
                continue                   # s51 reports writes, not changes
            t = self._base + t_ps / 1e12
            t = min(max(t, t0), t1)
            if on_now:
                driven += t - t_prev
            t_prev = t
            lv[pin] = val
            on_now = lv["en"] == 0 and lv["pwm"] == 0
            self.trace.update(f"{t_ps}:{pin}:{val};".encode())
            if val == 0 and pin in ("trig", "reject", "capture"):
                with self._lock:
                    rec = self.plant.observe({"trig": "trigger"}.get(pin, pin), t)
                if pin == "trig" and self.on_trigger:
                    self.on_trigger(self.plant.pulses["trigger"], rec.count, rec.belt_mm)
                elif pin == "capture" and self.on_capture:
                    self.on_capture(rec)
            elif val == 1 and pin == "capture":
                with self._lock:
                    caps = self.plant.captures
                    if caps and caps[-1].width_s is None:
                        caps[-1].width_s = t - caps[-1].t       # the flash's length, for the truth
        if on_now:
            driven += t1 - t_prev
        self._drive = driven / (t1 - t0)
        self.drive_log.append((t1, self._drive, lv["en"] == 0))

    def _noise(self, data: bytes, direction: str) -> bytes:
        p = self.scenario.line_noise
        if not p or not data:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self._rng.random() < p:
                out[i] ^= 1 << self._rng.randrange(8)
                self.corrupted[direction] += 1
        return bytes(out)

    def _uart_exchange(self, t1: float):
        s = self._s51
        try:
            data = os.read(s.uart_out, 65536)
        except BlockingIOError:
            data = b""
        if data:
            self._trace_out.update(data)
            self.bytes_moved["to_host"] += len(data)
            data = self._noise(data, "to_host")
            if self.uart_to_host is not None:
                self.uart_to_host += data
            elif self.master is not None:
                try:
                    os.write(self.master, data)
                except OSError as exc:
                    if exc.errno not in (errno.EAGAIN, errno.EIO):
                        raise
        incoming = b""
        if self.master is not None:
            try:
                incoming = os.read(self.master, 4096)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EIO):
                    raise
        while self._script and self._script[0][0] <= t1:
            incoming += self._script.pop(0)[1]
        if incoming:
            self._to_mcu += incoming
        if self._to_mcu:
            b = bytes(self._to_mcu[:1])
            del self._to_mcu[:1]
            self.trace.update(f">{_ps(t1)}:".encode() + b)
            self.bytes_moved["to_mcu"] += 1
            os.write(s.uart_in, self._noise(b, "to_mcu"))
            self._byte_sent = True

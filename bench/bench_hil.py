"""HIL figures: simulated seconds per wall second, the highest encoder rate counted without loss, firmware sizes."""

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stripeline.edge.link import McuLink  # noqa: E402
from stripeline.proto import uart as P  # noqa: E402
from stripeline.sim.hil import EmulatedMcu  # noqa: E402
from stripeline.sim.plant import Part, Scenario  # noqa: E402


def firmware_sizes():
    out = subprocess.run(["make", "-s", "-C", str(REPO / "mcu"), "sizes"], capture_output=True, text=True).stdout
    m = re.search(r"code (\d+) / (\d+) B, data (\d+) / (\d+) B.*stack (\d+) B free", out)
    if not m:
        return out.strip()
    code, cmax, data, dmax, stack = m.groups()
    return f"code {code}/{cmax} B, internal RAM {data}/{dmax} B used by variables, {stack} B left for the stack"


def _proc_cpu(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def calibration_loop() -> float:
    """A plain baseline of this machine's speed right now: millions of pure-Python loop steps per wall second."""
    n, t0 = 3_000_000, time.perf_counter()
    x = 0
    for i in range(n):
        x += i & 7
    return n / (time.perf_counter() - t0) / 1e6


def scripted_speed(seconds: float, poll_uart: str, quantum_s: float) -> tuple[float, float, str]:
    """A scripted host (no edge attached, deterministic): (sim-s per wall-s, sim-s per CPU-s of s51 + this
    process, trace hash). CPU-s is load-independent: on a shared machine wall figures swing with the others."""
    script = [(0.01, P.encode_command(P.CMD_SET_TRIGGER, 1, 20)), (0.02, P.encode_command(P.CMD_MOTOR, 2, True, 255))]
    script += [(0.05 + 0.1 * i, P.encode_command(P.CMD_HEARTBEAT, 0)) for i in range(int(seconds * 10))]
    sc = Scenario(parts=[Part(30.0, 60.0, i) for i in range(4)], start_mm=10.0)
    with EmulatedMcu(sc, host_script=script, duration_s=seconds, poll_uart=poll_uart, quantum_s=quantum_s) as st:
        t0, c0 = time.monotonic(), time.process_time()
        st.wait_until(seconds)
        wall = time.monotonic() - t0
        cpu = time.process_time() - c0 + _proc_cpu(st._s51.proc.pid)
        return seconds / wall, seconds / cpu, f"{st.trace_hash[:12]} count {st.plant.count}"


def hil_speed(seconds=4.0):
    """The previous method (UART input polled every serial tick) and the new one (polled only while a host
    byte waits), both at the default 1 ms quantum, and the new one at 2 ms, in the same run; then the new one
    with McuLink heartbeating and the belt moving."""
    before = scripted_speed(seconds, "always", 0.001)
    same_quantum = scripted_speed(seconds, "waiting", EmulatedMcu.QUANTUM_S)
    after = scripted_speed(seconds, "waiting", 0.002)
    sc = Scenario(parts=[Part(30.0, 60.0, i) for i in range(4)], start_mm=10.0)
    with EmulatedMcu(sc) as st, McuLink(st.url) as link:
        link.set_trigger(20)
        link.motor(True, 255)
        t0, s0 = time.monotonic(), st.t
        st.wait_until(s0 + seconds)
        linked = (st.t - s0) / (time.monotonic() - t0)
    return before, same_quantum, after, linked


def encoder_rate(rate_hz):
    """Belt fast enough for rate_hz encoder counts/s; after it stops, does the MCU's count equal the plant's?"""
    d = 5.0                                             # a 5 mm roller: 31.8 counts per mm
    cpm = 500 / (math.pi * d)
    sc = Scenario(roller_diameter_mm=d, speed_max_mm_s=rate_hz / cpm, motor_tau_s=0.05, wobble=0.0,
                  speed_noise=0.0, seed=2)
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=1.0) as link:
        link.motor(True, 255)
        st.wait_until(st.t + 1.6)                       # 1 s soft start, then full speed
        top = link.status().speed_cps
        link.motor(False)
        st.wait_until(st.t + 0.5)
        mcu = link.status().count
        return top, mcu, st.plant.count


def main():
    print("firmware:", firmware_sizes())
    calib = calibration_loop()
    load = os.getloadavg()[0]
    before, same_quantum, after, linked = hil_speed()
    print(f"machine: load average {load:.1f} on {os.cpu_count()} cores; plain baseline {calib:.1f} M pure-Python "
          f"loop steps/s (measured now: higher is a faster or less loaded machine)")
    print(f"HIL speed, scripted host, {EmulatedMcu.QUANTUM_S * 1e3:.0f} ms quantum: previous method (UART polled "
          f"every serial tick) {before[0]:.2f} sim-s/wall-s ({before[1]:.2f} per CPU-s); now (polled only while a "
          f"host byte waits) {same_quantum[0]:.2f} sim-s/wall-s ({same_quantum[1]:.2f} per CPU-s) [budget >= 1.0 "
          f"on the issue's slow machine, >= 4 here; per CPU-s is what two free cores give]; encoder count "
          f"{same_quantum[2].split()[-1]}, previous {before[2].split()[-1]}; at a 2 ms quantum (not the default) "
          f"{after[0]:.2f} ({after[1]:.2f} per CPU-s)")
    print(f"HIL speed with McuLink attached (heartbeats, status): {linked:.2f} sim-s/wall-s")
    best = 0
    for rate in (10_000, 50_000, 100_000, 150_000):
        t0 = time.monotonic()
        top, mcu, plant = encoder_rate(rate)
        ok = mcu == plant
        best = max(best, top) if ok else best
        print(f"encoder {rate / 1000:.0f} kHz asked: {top / 1000:.1f} kHz reached, MCU count {mcu}, plant {plant}: "
              f"{'no loss' if ok else f'LOST {plant - mcu}'} ({time.monotonic() - t0:.1f} s wall)")
    print(f"highest encoder rate shown without loss: {best / 1000:.1f} kHz")


if __name__ == "__main__":
    main()

"""`make fuzz`: every harness for a time budget (libFuzzer on the firmware, Hypothesis on the Python side); JSON out.

    .venv/bin/python fuzz/run.py [--seconds 60] [--only NAME ...] [--list]

The C harnesses (fuzz/fuzz_mcu.c) are built with clang -fsanitize=fuzzer,address,undefined into
build/fuzz/ and run with their corpus in build/fuzz/corpus/NAME; a crash leaves its input in
build/fuzz/artifacts/. A Python harness runs rounds of Hypothesis examples until its budget is spent;
its first failure (shrunk) is its crash. The JSON on standard output gives runs and crashes per
harness and in total; the exit code is 1 when anything crashed (or a C harness could not be built).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BUILD = REPO / "build" / "fuzz"
C_SOURCES = [REPO / "mcu" / name for name in ("conveyor.c", "sched.c", "link.c", "crc16.c")]
C_HARNESSES = {"mcu_frames": [], "mcu_commands": ["-DFUZZ_COMMANDS"]}
ROUND = 20   # Hypothesis examples per round of a Python harness
CFLAGS = ["-g", "-O1", "-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all",
          f"-I{REPO / 'proto'}", f"-I{REPO / 'mcu'}"]


def build_c(name: str, clang: str) -> Path:
    """The harness binary, rebuilt when a source is newer."""
    out = BUILD / name
    sources = [HERE / "fuzz_mcu.c", *C_SOURCES, *(REPO / "mcu").glob("*.h"), REPO / "proto" / "stripeline_proto.h"]
    if out.exists() and all(src.stat().st_mtime <= out.stat().st_mtime for src in sources):
        return out
    BUILD.mkdir(parents=True, exist_ok=True)
    cmd = [clang, *CFLAGS, *C_HARNESSES[name], str(HERE / "fuzz_mcu.c"), *map(str, C_SOURCES), "-o", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"building {name} failed:\n{done.stderr[-2000:]}")
    return out


def run_c(name: str, seconds: float, clang: str) -> dict:
    binary = build_c(name, clang)
    corpus = BUILD / "corpus" / name
    artifacts = BUILD / "artifacts"
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts.mkdir(parents=True, exist_ok=True)
    before = set(artifacts.iterdir())
    cmd = [str(binary), f"-max_total_time={max(1, int(round(seconds)))}", "-print_final_stats=1", "-timeout=10",
           "-rss_limit_mb=1024", f"-artifact_prefix={artifacts}/{name}-", str(corpus)]
    started = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120)
    runs = re.search(r"stat::number_of_executed_units:\s*(\d+)", done.stderr)
    found = sorted(str(p) for p in set(artifacts.iterdir()) - before)
    crashed = done.returncode != 0 or bool(found)
    result = {"kind": "libfuzzer", "runs": int(runs.group(1)) if runs else 0, "crashes": 1 if crashed else 0,
              "seconds": round(time.monotonic() - started, 1), "corpus": len(list(corpus.iterdir()))}
    if crashed:
        result["artifacts"] = found
        result["detail"] = done.stderr[-1500:]
    return result


def run_python(name: str, seconds: float, *, min_runs: int = 1) -> dict:
    """Rounds of Hypothesis examples until the budget is spent (and at least `min_runs` examples ran, however
    busy the machine); the first failure ends the harness."""
    import warnings

    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis.configuration import set_hypothesis_home_dir
    from hypothesis.errors import HypothesisWarning

    set_hypothesis_home_dir(str(BUILD / "hypothesis"))   # its caches in build/, not the checkout's root

    warnings.filterwarnings("ignore", category=HypothesisWarning)   # long reprs of big examples

    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    from harnesses import HARNESSES

    strategy_of, runner = HARNESSES[name]
    strategy = strategy_of()
    check, close = runner()
    runs = 0
    deadline = time.monotonic() + seconds

    # Short rounds, each run whole: an example skipped for the deadline would make a failure that is being
    # shrunk look flaky. A round overruns the budget by at most its own few examples.
    @settings(max_examples=ROUND, deadline=None, database=None, suppress_health_check=list(HealthCheck),
              phases=(Phase.generate, Phase.shrink), print_blob=False)
    @given(strategy)
    def prop(example):
        nonlocal runs
        runs += 1
        check(example)

    started = time.monotonic()
    result = {"kind": "hypothesis", "runs": 0, "crashes": 0}
    try:
        while time.monotonic() < deadline or runs < min_runs:
            prop()
    except Exception as exc:  # the harness's finding: kept as its report, the other harnesses still run
        inner = getattr(exc, "exceptions", None)
        shown = inner[0] if inner else exc
        result["crashes"] = 1
        result["detail"] = f"{type(shown).__name__}: {str(shown)[:1500]}"
        notes = getattr(shown, "__notes__", None) or getattr(exc, "__notes__", None)
        if notes:
            result["example"] = "\n".join(notes)[:1500]
    finally:
        close()
    result["runs"] = runs
    result["seconds"] = round(time.monotonic() - started, 1)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=float(os.environ.get("FUZZ_SECONDS", 60)),
                        help="budget per harness (default $FUZZ_SECONDS or 60)")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run only these harnesses")
    parser.add_argument("--list", action="store_true", help="list the harnesses and exit")
    parser.add_argument("--no-c", action="store_true", help="skip the libFuzzer harnesses (no clang here)")
    args = parser.parse_args(argv)
    if not (args.seconds > 0 and args.seconds < 1e6):
        parser.error(f"--seconds {args.seconds} is not a budget; give more than 0 and less than 1e6")
    sys.path.insert(0, str(HERE))
    from harnesses import HARNESSES

    names = list(C_HARNESSES) + list(HARNESSES)
    if args.list:
        print("\n".join(names))
        return 0
    chosen = args.only or names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        parser.error(f"unknown harness(es) {unknown}; known: {', '.join(names)}")
    clang = shutil.which(os.environ.get("CLANG", "clang"))
    report = {"seconds_per_harness": args.seconds, "harnesses": {}}
    for name in chosen:
        print(f"fuzz: {name} for {args.seconds:g} s", file=sys.stderr, flush=True)
        if name in C_HARNESSES:
            if args.no_c:
                continue
            if clang is None:
                report["harnesses"][name] = {"kind": "libfuzzer", "runs": 0, "crashes": 0,
                                             "error": "clang not found: `make fuzz` installs it (apt-get install "
                                                      "clang libclang-rt-14-dev)"}
                continue
            try:
                report["harnesses"][name] = run_c(name, args.seconds, clang)
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                report["harnesses"][name] = {"kind": "libfuzzer", "runs": 0, "crashes": 0, "error": str(exc)[-1500:]}
        else:
            report["harnesses"][name] = run_python(name, args.seconds)
    results = report["harnesses"].values()
    report["runs"] = sum(r["runs"] for r in results)
    report["crashes"] = sum(r["crashes"] for r in results)
    report["errors"] = sum(1 for r in results if "error" in r)
    print(json.dumps(report, indent=2))
    return 1 if report["crashes"] or report["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())

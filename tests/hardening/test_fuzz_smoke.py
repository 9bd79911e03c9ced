"""A short run of every fuzz harness (`make fuzz` runs them longer): no crash in a few seconds of each.

The libFuzzer harnesses need clang with its sanitizer runtimes, which `make fuzz` installs; `make test`
does not, so without clang they are skipped, saying so.
"""

import shutil
import sys
from pathlib import Path

import pytest

FUZZ = Path(__file__).resolve().parents[2] / "fuzz"
sys.path.insert(0, str(FUZZ))

import run  # noqa: E402  (fuzz/run.py: the runner make fuzz uses)
from harnesses import HARNESSES  # noqa: E402

SECONDS = 2.0


@pytest.mark.parametrize("name", sorted(HARNESSES))
def test_python_harness_finds_nothing(name):
    result = run.run_python(name, SECONDS, min_runs=10)
    assert result["runs"] >= 10
    assert result["crashes"] == 0, (result.get("detail"), result.get("example"))


@pytest.mark.parametrize("name", sorted(run.C_HARNESSES))
def test_libfuzzer_harness_finds_nothing(name, tmp_path, monkeypatch):
    clang = shutil.which("clang")
    if clang is None:
        pytest.skip("clang is not installed (make fuzz installs it): the firmware harnesses were not run")
    try:
        run.build_c(name, clang)
    except RuntimeError as exc:
        if "libclang_rt" in str(exc) or "cannot find" in str(exc):
            pytest.skip(f"clang's sanitizer runtimes are missing (make fuzz installs them): {str(exc)[-200:]}")
        raise
    monkeypatch.setattr(run, "BUILD", tmp_path)   # a fresh corpus: the smoke starts from nothing each time
    monkeypatch.setattr(run, "build_c", lambda n, c: Path(run.REPO / "build" / "fuzz" / n))
    result = run.run_c(name, SECONDS, clang)
    assert result["runs"] > 1000 and result["crashes"] == 0, result

"""Which firmware image the emulated MCU runs: a path given, else $STRIPELINE_FIRMWARE, else the image packaged
with the simulators (make -C mcu copies it there); a missing one is a clear error, never a source-tree search."""

from pathlib import Path

import pytest

from stripeline.sim import hil
from stripeline.sim.hil import FIRMWARE_ENV, HilError, ensure_firmware

REPO = Path(__file__).resolve().parents[2]


def test_the_packaged_image_is_the_one_make_builds(monkeypatch):
    monkeypatch.delenv(FIRMWARE_ENV, raising=False)
    built = REPO / "mcu" / "build" / "conveyor.ihx"
    found = ensure_firmware()
    assert found == hil.PACKAGED_FIRMWARE
    assert found.read_bytes() == built.read_bytes(), "make -C mcu did not refresh the packaged image"


def test_a_path_and_the_environment_override_the_package(tmp_path, monkeypatch):
    mine = tmp_path / "mine.ihx"
    mine.write_text(":00000001FF\n")
    monkeypatch.setenv(FIRMWARE_ENV, str(mine))
    assert ensure_firmware() == mine
    other = tmp_path / "other.ihx"
    other.write_text(":00000001FF\n")
    assert ensure_firmware(other) == other


@pytest.mark.parametrize("how", ["path", "env", "package"])
def test_a_missing_image_says_how_to_get_one(tmp_path, monkeypatch, how):
    missing = tmp_path / "nothing.ihx"
    monkeypatch.delenv(FIRMWARE_ENV, raising=False)
    if how == "env":
        monkeypatch.setenv(FIRMWARE_ENV, str(missing))
    if how == "package":
        monkeypatch.setattr(hil, "PACKAGED_FIRMWARE", missing)
    with pytest.raises(HilError) as err:
        ensure_firmware(missing if how == "path" else None)
    assert str(missing) in str(err.value) and "make -C mcu" in str(err.value)

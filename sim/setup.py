"""Puts the firmware image that `make -C mcu` builds into stripeline-sim's wheel, checked against its sources.

Built from a checkout (../mcu beside this folder), the build runs `make -C ../mcu` first (sdcc; it rebuilds the
image when a source changed and copies it, with its sums, into stripeline/sim/firmware/), then refuses an image
that does not match its sources. Built from an sdist, the image it carries must match its own sums. Everything
else about the distribution is in pyproject.toml.
"""

import importlib.util
import shutil
import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
FIRMWARE = HERE / "stripeline" / "sim" / "firmware" / "__init__.py"
MCU = HERE.parent / "mcu"


def _firmware_module():
    """stripeline.sim.firmware, loaded from its file (standard library only: the build env has no stripeline)."""
    spec = importlib.util.spec_from_file_location("_stripeline_sim_firmware", FIRMWARE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class BuildWithFirmware(build_py):
    """build_py that makes (in a checkout) and checks the firmware image before copying the package data."""

    def run(self):
        if getattr(self, "editable_mode", False):
            # `pip install -e` (make setup): the package runs from the checkout, whose image hil.py checks at use
            return super().run()
        firmware = _firmware_module()
        image = FIRMWARE.with_name(firmware.IMAGE)
        mcu = MCU if (MCU / "Makefile").is_file() else None
        if mcu is not None:
            make = shutil.which("make")
            built = subprocess.run([make, "-s", "-C", str(mcu)], capture_output=True, text=True) if make else None
            if built is None or built.returncode != 0:
                said = built.stdout[-800:] + built.stderr[-800:] if built else "no `make` on PATH"
                raise SystemExit(f"stripeline-sim: `make -C {mcu}` failed, so the wheel has no firmware image "
                                 f"(needs sdcc: `make sysdeps` installs it):\n{said}")
        if not image.is_file():
            raise SystemExit(f"stripeline-sim: no firmware image at {image}: build the wheel from a stripeline "
                             f"checkout with sdcc installed (`make -C mcu` makes it)")
        problem = firmware.stale(image, mcu)
        if problem:
            raise SystemExit(f"stripeline-sim: {problem}")
        super().run()


setup(cmdclass={"build_py": BuildWithFirmware})

"""The conveyor firmware image the simulators run (package data) and its check against the sources it came from.

`make -C mcu` copies build/conveyor.ihx here and writes conveyor.sha256 beside it (sha256sum of the image's
sources, mcu/*.c and *.h as the Makefile compiles them, and of the image). In a source checkout an image whose
sources have changed since is stale, and `stale()` says which file; an installed package has no sources to
compare with, only the image against its own line. Standard library only: sim's setup.py runs it at wheel build.
"""

from __future__ import annotations

import hashlib
from importlib.resources import files
from pathlib import Path

IMAGE = "conveyor.ihx"
SUMS = "conveyor.sha256"
BUILT = "build/conveyor.ihx"            # the image's name in the sums, as make sees it from mcu/
# mcu/ of the checkout this package sits in (sim/stripeline/sim/firmware/ -> the repository), if it does
CHECKOUT_MCU = Path(__file__).resolve().parents[4] / "mcu"
REBUILD = "run `make -C mcu` in the stripeline checkout"


def image_path() -> Path:
    """Where the packaged image is (it may be missing: a checkout before `make -C mcu`)."""
    resource = files(__name__).joinpath(IMAGE)
    # s51 needs a file on disk: pip installs wheels unpacked; a zipped install gives a path that is no file,
    # which the emulator reports as a missing image
    return resource if isinstance(resource, Path) else Path(str(resource))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_sums(path: Path) -> dict[str, str]:
    """sha256sum's lines ('<hex>  name', or ' *name' in binary mode) -> {name: hex}; ValueError naming a bad line."""
    sums = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        digest, _, name = line.partition(" ")
        name = name.lstrip(" *")
        if len(digest) != 64 or not name or any(c not in "0123456789abcdef" for c in digest):
            raise ValueError(f"{path}:{number}: not a sha256sum line: {line[:80]!r}")
        sums[name] = digest
    return sums


_CHECKOUT = object()


def stale(image: Path, mcu_dir=_CHECKOUT) -> str | None:
    """Why `image` is not what its sources build (a sentence saying what to do), or None when it is.

    The image must match the sums file beside it; with `mcu_dir` (a checkout's mcu/, used when it has a
    Makefile; by default CHECKOUT_MCU, None for none) every source listed there must be unchanged too."""
    if mcu_dir is _CHECKOUT:
        mcu_dir = CHECKOUT_MCU
    sums_path = image.with_name(SUMS)
    try:
        sums = read_sums(sums_path)
    except FileNotFoundError:
        return f"no {SUMS} beside the firmware image {image}, so it cannot be checked against its sources: {REBUILD}"
    except (OSError, ValueError) as exc:
        return f"the firmware image's sums are unreadable ({exc}): {REBUILD}"
    if sums.get(BUILT) != _sha256(image):
        return f"the firmware image {image} is not the one {sums_path} was written for: {REBUILD}"
    if mcu_dir is None or not (mcu_dir / "Makefile").is_file():
        return None                       # an installed package: no sources to compare with
    for name, digest in sums.items():
        if name == BUILT:
            continue
        source = mcu_dir / name
        if not source.is_file():
            return f"the firmware image was built from {source}, which is gone: {REBUILD}"
        if _sha256(source) != digest:
            return f"the firmware image {image} is stale: {source.resolve()} changed since it was built: {REBUILD}"
    return None

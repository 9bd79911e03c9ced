"""The station's commands: start and stop the belt, load a recipe (served as cmd/start, cmd/stop, cmd/recipe)."""

from __future__ import annotations

from typing import Callable

from ..errors import StripelineError
from .faults import Faults
from .ports import Mcu, Pipeline


class DaemonError(StripelineError):
    """The daemon cannot do what was asked as configured; the message says what to change."""


Command = Callable[[dict], dict]


class Controls:
    """Each command takes the request dict and returns the reply's fields. `running` is whether the belt
    was last asked to run (start-up or cmd/start). `mcu` is None in a replay: start and stop are refused."""

    def __init__(self, mcu: Mcu | None, pipeline: Pipeline, faults: Faults) -> None:
        self.mcu = mcu
        self.pipeline = pipeline
        self.faults = faults
        self.running = False

    def commands(self) -> dict[str, Command]:
        return {"start": self.start, "stop": self.stop, "recipe": self.recipe}

    def start(self, request: dict) -> dict:
        self._mcu("start").motor(True)
        self.faults.clear()
        self.running = True
        return {"running": True}

    def stop(self, request: dict) -> dict:
        self._mcu("stop").motor(False)
        self.running = False
        return {"running": False}

    def recipe(self, request: dict) -> dict:
        path = request.get("recipe")
        if not path:
            raise DaemonError("cmd/recipe needs {\"recipe\": \"path/to/recipe.toml\"} (a path on the station)")
        self.pipeline.reload(path)
        return {"recipe": str(path)}

    def _mcu(self, what: str) -> Mcu:
        if self.mcu is None:
            raise DaemonError(f"this station has no MCU link (replay): nothing to {what}")
        return self.mcu

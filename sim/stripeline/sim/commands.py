"""The simulators' commands for the `stripeline` tree: word -> (summary, registering functions). No imports.

`calibrate`, `oneshot` and `mcu` are the edge's words: the simulators add their steps to them."""

COMMANDS = {
    "demo": ("run the whole simulated station and its web dashboard", ("stripeline.sim.demo",)),
    "calibrate": ("", ("stripeline.sim.cli:register_calibrate",)),
    "oneshot": ("", ("stripeline.sim.cli:register_oneshot",)),
    "mcu": ("", ("stripeline.sim.cli:register_mcu",)),
}

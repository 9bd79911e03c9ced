"""The simulators' commands for the `stripeline` tree: word -> (summary, modules registering it). No imports."""

COMMANDS = {
    "demo": ("run the whole simulated station and its web dashboard", ("stripeline.sim.demo",)),
}

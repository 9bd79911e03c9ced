"""The host part's commands for the `stripeline` tree: word -> (summary, modules registering it). No imports."""

COMMANDS = {
    "host": ("dashboards that watch stations over Zenoh", ("stripeline.host.cli",)),
    "router": ("a Zenoh router (Python, mode=router) relaying between stations and hosts",
               ("stripeline.host.cli:register_router",)),
}

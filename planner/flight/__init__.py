"""The processes that drive the core: one agent step per measurement, wherever it comes from.

`simulate` runs a whole team offline; `fly` is the per-vehicle planner process that
flies one agent over MAVLink (`vehicle_io`), with its SQLite store (`store`, `restore`),
its peers on UDP (`peers`), the geotagging of readings (`readings`), and the child
processes of `gpht run` (`processes`, `sitl`). It may import the core, the recording
and `vehicle_io`, never the CLI.
"""

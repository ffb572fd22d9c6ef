"""The pure core: the GP-HT algorithm and its scores, with no I/O and no clock.

GP regression (`gp`) and its learnt hyperparameters (`learn`), the hot-region map and
its circles (`hotspots`), relocation of the planned points out of the circles
(`relocation`), sharing between agents (`sharing`), one agent's step (`agent`), the
methods behind one protocol (`methods`), the `safe` method and its routing (`safe`,
`routing`), and the
figures a run is scored by (`metrics`, `exposure`, `record`). Everything here takes
arrays and dataclasses and returns new ones; it may import only `planner.scenario` and
`planner.errors` of ours (checked by `make lint`).
"""

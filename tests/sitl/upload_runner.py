"""Leave a mission upload open on one real SITL autopilot, as a planner killed mid-upload
does, then upload again on the same link and ids, as the restarted planner does; inside
the private network namespace the test made (`unshare -n`). Prints one JSON line: how
each of the two tries ended and whether the mission on board is the second upload's.
Everything it started is stopped by pid.

    python tests/sitl/upload_runner.py ardupilot|px4 OUT SPEEDUP
"""

from __future__ import annotations

import json
import sys

from sitl_support import HOME, one_vehicle

from sim_stub.testing import leave_upload_open
from vehicle_io.errors import MissionRejectedError


def main(kind: str, out: str, speedup: float) -> int:
    with one_vehicle(kind, out, speedup) as v:
        lat, lon, _ = HOME
        points = [(lat + 2e-4 * k, lon + 1e-4 * k, 20.0) for k in range(1, 5)]
        items = v.waypoint_mission(points, acceptance_m=1.0)
        leave_upload_open(v, items, received=1)
        tries = []
        for _ in range(2):
            try:
                v.upload_mission(items)
                tries.append("accepted")
                break
            except MissionRejectedError as exc:
                tries.append(exc.result_name)
        on_board = v.holds_mission(items)
        v.clear_mission()  # PX4 SITL keeps its mission in the build's rootfs
    print(json.dumps({"tries": tries, "on_board": on_board}), flush=True)
    return 0


if __name__ == "__main__":
    k, o, sp = sys.argv[1:4]
    sys.exit(main(k, o, float(sp)))

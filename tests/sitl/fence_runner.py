"""Put a geofence on one real SITL autopilot through vehicle_io, inside the private
network namespace the test made (`unshare -n`): start SITL with `planner.flight.sitl`
(the code `gpht run --sitl` uses), connect, upload the fence, download it back, enable
it, and read the parameters back. Prints one JSON line with what came back; everything
it started is stopped by pid.

    python tests/sitl/fence_runner.py ardupilot|px4 OUT SPEEDUP
"""

from __future__ import annotations

import json
import sys

from sitl_support import HOME, one_vehicle

from vehicle_io.fence import Fence


def survey_fence() -> Fence:
    """The field around home with a no-fly square and a no-fly circle in it."""
    lat, lon, _ = HOME
    d = 0.0015  # about 165 m north-south, 135 m east-west
    area = ((lat - d, lon - d), (lat - d, lon + d), (lat + d, lon + d), (lat + d, lon - d))
    no_fly = ((lat + 4e-4, lon + 4e-4), (lat + 4e-4, lon + 8e-4), (lat + 8e-4, lon + 8e-4),
              (lat + 8e-4, lon + 4e-4))  # fmt: skip
    return Fence(inclusions=(area,), exclusions=(no_fly,),
                 circles=((lat - 6e-4, lon - 6e-4, 25.0),))  # fmt: skip


def main(kind: str, out: str, speedup: float) -> int:
    with one_vehicle(kind, out, speedup) as v:
        fence = survey_fence()
        sent = v.upload_fence(fence)
        back = v.download_fence()
        v.enable_fence("rtl")
        ap = v.autopilot
        names = [n for n in (ap.fence_enable_param, ap.fence_type_param,
                             ap.fence_action_param) if n]  # fmt: skip
        params = {n: v.get_param(n) for n in names}
        # PX4 SITL keeps its fence (dataman) in the build's rootfs across runs: one
        # left there would refuse the next flights' missions.
        v.clear_fence()
    print(json.dumps({"sent": sent, "fence": fence_json(fence), "back": fence_json(back),
                      "params": params}), flush=True)  # fmt: skip
    return 0


def fence_json(f: Fence) -> dict:
    return {"inclusions": f.inclusions, "exclusions": f.exclusions, "circles": f.circles}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], float(sys.argv[3])))

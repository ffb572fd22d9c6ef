"""Geofences against the real stub (`python -m sim_stub` on loopback), both personalities:
upload, download and clear through vehicle_io; a fence the vehicle refuses; the fence
parameters set by `enable_fence` and read back (PARAM_REQUEST_READ); and breaches in
flight, reported the autopilot's way and acted on, checked against the stub's truth log
of where the vehicle really flew.

The protocol tests share one stub per personality, each on its own vehicle (a stub
vehicle answers whoever spoke last). Each flight has a stub of its own, so that its
truth log can be read once the stub has stopped. Every stub is stopped by its pid.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner.scenario import load
from sim_stub.testing import StubProcess
from sim_stub.truth_log import read_events, read_track
from vehicle_io.client import Vehicle
from vehicle_io.errors import MissionRejectedError
from vehicle_io.fence import Fence
from vehicle_io.geodesy import GeoFrame
from vehicle_io.mav import mavlink
from vehicle_io.telemetry import Event, ModeChanged, Reached, StatusText

pytestmark = pytest.mark.stub

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "missions" / "paper.toml"
GEO = GeoFrame.from_scenario(load(CONFIG))
M_PER_UNIT = GEO.metres_per_unit  # 200 m across the domain
ALT = 20.0
PERSONALITIES = ["ardupilot", "px4"]


def start(personality: str, *extra: str, vehicles: int = 1) -> StubProcess:
    return StubProcess("--speedup", "20", "--config", str(CONFIG), "--personality",
                       personality, *extra, vehicles=vehicles, timeout=30)  # fmt: skip


def url(stub: StubProcess, sysid: int) -> str:
    return f"udpout:127.0.0.1:{stub.port + sysid - 1}"


def latlon(x: float, y: float) -> tuple[float, float]:
    lat, lon, _ = GEO.to_geodetic(x, y)
    return float(lat), float(lon)


def square(cx: float, cy: float, half_m: float) -> tuple[tuple[float, float], ...]:
    """A square of side 2 half_m metres around the domain point (cx, cy)."""
    h = half_m / M_PER_UNIT
    return tuple(latlon(cx + dx, cy + dy) for dx, dy in ((-h, -h), (h, -h), (h, h), (-h, h)))


class Layout:
    """Shapes placed from a vehicle's home: `target` is `reach_m` from home towards the
    middle of the field, `away` as far the other way (domain units)."""

    def __init__(self, stub: StubProcess, sysid: int, reach_m: float = 50.0) -> None:
        lat, lon, _ = stub.home(sysid)
        hx, hy = (float(v) for v in GEO.from_geodetic(lat, lon))
        d = np.array([0.5 - hx, 0.5 - hy])
        d /= np.linalg.norm(d)
        step = reach_m / M_PER_UNIT
        self.home = (hx, hy)
        self.target = (hx + d[0] * step, hy + d[1] * step)
        self.away = (hx - d[0] * step, hy - d[1] * step)
        self.area = square(0.5, 0.5, 130.0)  # the field and 30 m around it

    def metres_from(self, p: tuple[float, float], x: float, y: float) -> float:
        return math.hypot(x - p[0], y - p[1]) * M_PER_UNIT


@pytest.fixture(scope="module", params=PERSONALITIES)
def stub(request):
    s = start(request.param, vehicles=3)
    request.addfinalizer(s.stop)
    s.personality = request.param
    return s


@pytest.fixture
def connect():
    opened: list[Vehicle] = []

    def open_(stub: StubProcess, sysid: int) -> Vehicle:
        v = Vehicle.connect(url(stub, sysid), target_system=sysid, timeout=10)
        opened.append(v)
        return v

    yield open_
    for v in opened:
        v.close()


def survey_fence(lay: Layout) -> Fence:
    return Fence(inclusions=(lay.area,), exclusions=(square(*lay.away, 10.0),),
                 circles=((*latlon(*lay.target), 25.0),))  # fmt: skip


@pytest.mark.timeout(60)
def test_fence_upload_download_clear(stub, connect):
    v = connect(stub, 1)
    fence = survey_fence(Layout(stub, 1))
    mission = v.download_mission()
    assert v.upload_fence(fence) == 4 + 4 + 1
    assert v.download_fence() == fence
    assert v.download_mission() == mission  # the waypoint mission is another list
    v.clear_fence()
    assert v.download_fence() == Fence()
    assert v.upload_fence(fence) == 9
    assert v.upload_fence(Fence()) == 0  # an empty upload clears too
    assert v.download_fence().empty


@pytest.mark.timeout(60)
def test_bad_fence_is_refused_and_the_old_one_kept(stub, connect):
    v = connect(stub, 2)
    lay = Layout(stub, 2)
    good = survey_fence(lay)
    v.upload_fence(good)
    v.poll(0)  # forget the texts so far
    bad = Fence(inclusions=(lay.area,), exclusions=(square(*lay.away, 10.0)[:2],))
    with pytest.raises(MissionRejectedError) as e:
        v.upload_fence(bad)
    assert e.value.result_name == "MAV_MISSION_ERROR"
    assert str(e.value) == "fence rejected by system 2: MAV_MISSION_ERROR"
    texts = [ev.text for ev in v.poll(0.5) if isinstance(ev, StatusText)]
    if stub.personality == "ardupilot":  # AC_PolyFence_loader's words
        assert texts[:2] == ["Invalid vertex count (2)", "Fence validation failed"]
    assert v.download_fence() == good
    zero = Fence(circles=((*latlon(*lay.target), 0.0),))
    if stub.personality == "ardupilot":  # PX4 takes any radius at upload
        with pytest.raises(MissionRejectedError):
            v.upload_fence(zero)
        assert v.download_fence() == good


@pytest.mark.timeout(60)
def test_enable_fence_sets_the_parameters(stub, connect):
    v = connect(stub, 3)
    if stub.personality == "ardupilot":
        assert (v.get_param("FENCE_ENABLE"), v.get_param("FENCE_TYPE")) == (0, 7)
        v.set_param("FENCE_TYPE", 1, integer=True)  # an altitude ceiling only
        v.enable_fence()
        # read back with PARAM_REQUEST_READ: the polygon bit added, the ceiling kept
        assert v.get_param("FENCE_ENABLE") == 1
        assert v.get_param("FENCE_TYPE") == 1 | 4
        assert v.get_param("FENCE_ACTION") == 1  # RTL or Land
        v.enable_fence("report")
        assert v.get_param("FENCE_ACTION") == 0
    else:
        assert v.get_param("GF_ACTION") == 2  # PX4's default: Hold
        v.enable_fence()
        assert v.get_param("GF_ACTION") == 3  # Return
        v.enable_fence("hold")
        assert v.get_param("GF_ACTION") == 2
    with pytest.raises(ValueError, match="no fence action 'loiter'"):
        v.enable_fence("loiter")


@pytest.mark.timeout(60)
def test_enabling_the_fence_leaves_copters_default_circle_off(stub, connect):
    # A stock copter (FENCE_ENABLE 0, FENCE_TYPE 7) would, on FENCE_ENABLE = 1, also
    # check its 150 m circle round home, which cut a site survey on ArduCopter SITL.
    # Fences the user had on stay as they were.
    if stub.personality != "ardupilot":
        pytest.skip("PX4 has no FENCE_TYPE")
    v = connect(stub, 3)
    v.enable_fence()
    assert (v.get_param("FENCE_ENABLE"), v.get_param("FENCE_TYPE")) == (1, 7 & ~2)
    v.set_param("FENCE_TYPE", 7, integer=True)
    v.enable_fence()  # on already: the circle is the user's
    assert v.get_param("FENCE_TYPE") == 7


def fly_to(v: Vehicle, point: tuple[float, float], fence: Fence, action: str) -> None:
    v.upload_fence(fence)
    v.enable_fence(action)
    v.takeoff(ALT)
    v.upload_mission(v.waypoint_mission(GEO.waypoints([point], ALT), acceptance_m=1.0))
    v.start_mission()


def watch(v: Vehicle, until) -> list[Event]:
    """The events received until `until(events)` holds (bounded by the test timeout)."""
    events: list[Event] = []
    while not until(events):
        events += v.poll(0.5)
    return events


def texts_of(events: list[Event]) -> list[str]:
    return [e.text for e in events if isinstance(e, StatusText)]


def breached_texts(personality: str) -> list[str]:
    if personality == "ardupilot":
        return ["Polygon fence breached"]  # AC_Fence::print_fence_message("breached")
    return ["Geofence: approaching or outside geofence", "Failsafe activated"]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_breach_of_an_exclusion_circle_returns(personality, tmp_path):
    """Sent to the middle of a no-fly circle, the vehicle reports the breach as it enters
    it and returns to launch (FENCE_ACTION 1 / GF_ACTION 3)."""
    truth = tmp_path / "truth.jsonl"
    s = start(personality, "--truth-log", str(truth))
    try:
        lay = Layout(s, 1)
        v = Vehicle.connect(url(s, 1), target_system=1, timeout=10)
        try:
            fly_to(v, lay.target, survey_fence(lay), "rtl")
            texts = texts_of(watch(v, lambda _: v.telemetry.mode_role == "rtl"))
            assert [t for t in texts if t in breached_texts(personality)] == \
                breached_texts(personality)
            status = v.telemetry.messages.get("FENCE_STATUS")
            if personality == "ardupilot":
                assert status is not None
                assert (status.breach_status, status.breach_count, status.breach_type) == (
                    1, 1, mavlink.FENCE_BREACH_BOUNDARY)
                assert status.breach_time > 0
            else:
                assert status is None  # PX4 has no FENCE_STATUS stream
            v.wait_landed(120)
        finally:
            v.close()
    finally:
        status_code, out = s.stop()
    assert status_code == 0, out
    breach = read_events(truth, 1, "fence_breach")
    assert len(breach) == 1 and breach[0]["shape"] == "circle"
    assert breach[0]["action"] == "RTL"
    # where it was when the breach was seen: just inside the circle's edge
    assert 23.0 <= lay.metres_from(lay.target, breach[0]["x"], breach[0]["y"]) <= 25.0
    track = read_track(truth, 1)
    # it turned back well short of the waypoint, and came home
    closest = min(lay.metres_from(lay.target, x, y) for _, x, y, _ in track)
    assert closest > 5.0
    t, x, y, alt = track[-1]
    assert lay.metres_from(lay.home, x, y) < 1.0 and alt < 0.1
    assert read_events(truth, 1, "fence_cleared")  # it left the circle on its way home


@pytest.mark.timeout(120)
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_breach_of_an_exclusion_polygon_reported_only(personality, tmp_path):
    """With the report-only action (FENCE_ACTION 0 / GF_ACTION 1, Warning) the breach is
    reported and the mission flies on into the no-fly polygon."""
    truth = tmp_path / "truth.jsonl"
    s = start(personality, "--truth-log", str(truth))
    try:
        lay = Layout(s, 1)
        v = Vehicle.connect(url(s, 1), target_system=1, timeout=10)
        try:
            fence = Fence(inclusions=(lay.area,), exclusions=(square(*lay.target, 15.0),))
            fly_to(v, lay.target, fence, "report")
            events = watch(v, lambda evs: any(isinstance(e, Reached) for e in evs))
            assert [t for t in texts_of(events) if t in breached_texts(personality)] == \
                breached_texts(personality)
            # no mode change but the mission's own (PX4 holds once it is done)
            roles = {v.autopilot.role_of(e.mode) for e in events if isinstance(e, ModeChanged)}
            assert not roles & {"rtl", "land"}
        finally:
            v.close()
    finally:
        s.stop()
    breach = read_events(truth, 1, "fence_breach")
    assert [(b["shape"], b["action"]) for b in breach] == [("exclusion", "report")]
    track = read_track(truth, 1)
    # it flew on to the waypoint (reached within its 1 m acceptance radius)
    assert min(lay.metres_from(lay.target, x, y) for _, x, y, _ in track) < 3.0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_leaving_the_inclusion_polygon_lands(personality, tmp_path):
    """Sent out of a small survey area with the land action, it lands outside it, just
    past the edge."""
    truth = tmp_path / "truth.jsonl"
    s = start(personality, "--truth-log", str(truth))
    try:
        lay = Layout(s, 1, reach_m=80.0)
        v = Vehicle.connect(url(s, 1), target_system=1, timeout=10)
        try:
            fence = Fence(inclusions=(square(*lay.home, 30.0),))
            fly_to(v, lay.target, fence, "land")
            watch(v, lambda _: v.telemetry.mode_role == "land")
            v.wait_landed(120)
        finally:
            v.close()
    finally:
        s.stop()
    breach = read_events(truth, 1, "fence_breach")
    assert [(b["shape"], b["action"]) for b in breach] == [("inclusion", "LAND")]
    _, x, y, alt = read_track(truth, 1)[-1]
    # outside the square (every point outside is 30 m or more from its centre), and
    # short of the waypoint 80 m out (the breach is seen within 43 m, braking takes 10)
    assert alt < 0.1 and 30.0 < lay.metres_from(lay.home, x, y) < 70.0

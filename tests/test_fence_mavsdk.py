"""Geofences between MAVSDK-Python 4.x (its geofence plugin, unmodified) and vehicle_io,
through the stub over loopback: what one uploads the other downloads equal."""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point, Polygon

from sim_stub.testing import StubProcess
from vehicle_io.client import Vehicle
from vehicle_io.fence import Fence

pytestmark = pytest.mark.stub


@pytest.fixture(params=["ardupilot", "px4"])
def stub(request):
    s = StubProcess("--speedup", "10", "--personality", request.param)
    yield s
    status, out = s.stop()
    assert status == 0, out


def survey(lat0: float, lon0: float, shift: float = 0.0) -> Fence:
    d = 1e-3
    return Fence(
        inclusions=(((lat0 - d, lon0 - d), (lat0 - d, lon0 + d), (lat0 + d, lon0 + d),
                     (lat0 + d, lon0 - d)),),
        exclusions=(((lat0 + 2e-4 + shift, lon0 + 2e-4), (lat0 + 2e-4, lon0 + 5e-4),
                     (lat0 + 5e-4, lon0 + 3e-4)),),
        circles=((lat0 - 4e-4, lon0 - 4e-4 + shift, 20.0),),
    )  # fmt: skip


def to_mavsdk(f: Fence) -> GeofenceData:
    def poly(p, kind):
        return Polygon([Point(lat, lon) for lat, lon in p], kind)

    return GeofenceData(
        polygons=[poly(p, FenceType.INCLUSION) for p in f.inclusions]
        + [poly(p, FenceType.EXCLUSION) for p in f.exclusions],
        circles=[Circle(Point(lat, lon), r, FenceType.EXCLUSION) for lat, lon, r in f.circles],
    )


def from_mavsdk(g: GeofenceData) -> Fence:
    def pts(p):
        return tuple((q.latitude_deg, q.longitude_deg) for q in p.points)

    return Fence(
        inclusions=tuple(pts(p) for p in g.polygons if p.fence_type == FenceType.INCLUSION),
        exclusions=tuple(pts(p) for p in g.polygons if p.fence_type == FenceType.EXCLUSION),
        circles=tuple((c.point.latitude_deg, c.point.longitude_deg, c.radius)
                      for c in g.circles if c.fence_type == FenceType.EXCLUSION),
    )  # fmt: skip


async def with_geofence(port: int, job):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = await m.first_autopilot(timeout_s=10)
    assert system is not None
    async with m:
        return await job(GeofenceAsync(system))


@pytest.mark.timeout(90)
def test_mavsdk_and_vehicle_io_read_each_others_fence(stub):
    lat0, lon0, _ = stub.home()
    theirs, ours = survey(lat0, lon0), survey(lat0, lon0, shift=1e-4)

    asyncio.run(with_geofence(stub.port, lambda g: g.upload_geofence(to_mavsdk(theirs))))
    with Vehicle.connect(f"udpout:127.0.0.1:{stub.port}", timeout=10) as v:
        assert v.download_fence() == theirs
        v.upload_fence(ours)
    got = asyncio.run(with_geofence(stub.port, lambda g: g.download_geofence()))
    assert from_mavsdk(got) == ours

"""Matching reached points to the remaining plan (`planner.flight.matching`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planner.flight.matching import Matching

pytestmark = pytest.mark.unit


def test_in_plan_answers_as_slot_of_does_for_each_point():
    """The progress watch asks which points of an upload are still in the plan, all at
    once (`Matching.in_plan`): the same answer as asking `slot_of` point by point."""
    rng = np.random.default_rng(4)
    plan = rng.random((12, 2))
    m = Matching()
    m.state = SimpleNamespace(plan=plan)  # type: ignore[attr-defined]
    points = np.vstack([plan[[3, 0, 11]], rng.random((4, 2)), plan[[3]]])
    rng.shuffle(points)
    expected = [m.slot_of(p) is not None for p in points]
    assert m.in_plan(points).tolist() == expected and sum(expected) == 4
    assert m.in_plan(np.empty((0, 2))).tolist() == []
    m.state = SimpleNamespace(plan=np.empty((0, 2)))  # type: ignore[attr-defined]
    assert m.in_plan(points).tolist() == [False] * len(points)


def test_the_item_flown_to_counts_only_what_came_after_the_mission_was_made_current():
    """`current_seq` is the index into the mission on board: a MISSION_CURRENT or a
    reached event received before that mission's first item was made current may count
    the items of the mission before. A top-up that took such a stale MISSION_CURRENT as
    the new mission's sent a vehicle straight to an item far ahead, across a no-fly
    zone (the stub, under load)."""
    from planner.flight.uploading import Upload

    telemetry = SimpleNamespace(mission_seq=4, mission_current_received=10.0)
    m = Matching()
    m.vehicle = SimpleNamespace(telemetry=telemetry)  # type: ignore[attr-defined]
    m.uploads = [Upload(11.0, np.zeros((6, 2)), [], current_since=11.5)]  # type: ignore[attr-defined]
    assert m.current_seq() is None  # MISSION_CURRENT from before: unknown
    m.last_reached = (3, 11.2)  # reached before the item was set: the old mission's
    assert m.current_seq() is None
    telemetry.mission_seq, telemetry.mission_current_received = 1, 11.6
    assert m.current_seq() == 1
    m.last_reached = (2, 11.7)  # reached ahead of MISSION_CURRENT: one past it
    assert m.current_seq() == 3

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

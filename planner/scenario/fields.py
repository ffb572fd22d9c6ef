"""Truth fields: the world that sensors sample.

Every field is a callable taking points of shape (..., 2) in domain units and returning
values of shape (...). Select one by name and parameters with `make_field(spec)`, where
`spec` is the `[field]` table of a scenario (`planner.scenario.schema.FieldSpec`). Kind
`family` is one field of a family of random fields (`planner.scenario.families`), drawn
again from its name and index.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    # The schema names FIELD_KINDS (below), so it is imported for the types alone.
    from planner.scenario.schema import FieldSpec

Field = Callable[[np.ndarray], np.ndarray]
FIELD_KINDS = ("paper", "sources", "grid", "family")


def paper(points: np.ndarray) -> np.ndarray:
    """Section V of the paper: g(x, y) = sin(2 pi x) + cos(4 pi y), on [0, 1]^2."""
    p = np.asarray(points, dtype=float)
    return np.sin(2 * np.pi * p[..., 0]) + np.cos(4 * np.pi * p[..., 1])


@dataclass(frozen=True)
class Sources:
    """A background plus Gaussian point sources: sum_k s_k exp(-|x - c_k|^2 / (2 w_k^2))."""

    centers: np.ndarray  # (k, 2)
    strengths: np.ndarray  # (k,)
    widths: np.ndarray  # (k,)
    background: float = 0.0

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)[..., None, :]
        d2 = np.sum((p - self.centers) ** 2, axis=-1)
        return self.background + np.sum(
            self.strengths * np.exp(-d2 / (2 * self.widths**2)), axis=-1
        )


@dataclass(frozen=True)
class GridField:
    """Values from a 2-D array spanning the domain, bilinear between cells.

    values[i, j] is the field at x = xs[j], y = ys[i] (row = y, as an image)."""

    values: np.ndarray
    x_range: tuple[float, float]
    y_range: tuple[float, float]

    @cached_property
    def _interp(self):
        from scipy.interpolate import RegularGridInterpolator  # costly import: grid fields only

        ny, nx = self.values.shape
        xs = np.linspace(*self.x_range, nx)
        ys = np.linspace(*self.y_range, ny)
        return RegularGridInterpolator(
            (ys, xs), self.values, method="linear", bounds_error=False, fill_value=None
        )

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        # The interpolator turns a single point (2,) into (1,): give back shape (...)
        # as every field does, so a single reading is a 0-d value.
        return self._interp(np.stack([p[..., 1], p[..., 0]], axis=-1)).reshape(p.shape[:-1])


def make_field(
    spec: FieldSpec,
    x_range: tuple[float, float] = (0.0, 1.0),
    y_range: tuple[float, float] = (0.0, 1.0),
    base_dir: Path | None = None,
) -> Field:
    """Build the field a scenario's `[field]` table describes (validated by the loader)."""
    kind = spec.kind
    if kind == "paper":
        return paper
    if kind == "sources":
        assert spec.sources is not None  # the loader requires them for this kind
        srcs = spec.sources
        return Sources(
            centers=np.array([[s.x, s.y] for s in srcs], dtype=float),
            strengths=np.array([s.strength for s in srcs], dtype=float),
            widths=np.array([s.width for s in srcs], dtype=float),
            background=float(spec.background),
        )
    if kind == "grid":
        assert spec.path is not None  # the loader requires it for this kind
        path = Path(spec.path)
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        values = np.load(path)
        return GridField(np.asarray(values, dtype=float), x_range, y_range)
    if kind == "family":
        from planner.scenario.families import generate

        assert spec.family is not None  # the loader requires it for this kind
        return generate(spec.family, spec.index, x_range, y_range, spec.family_seed).field
    raise ValueError(f"unknown field kind {kind!r}")

"""The test grid X_test: the one place its geometry is worked out.

A `Grid` is the n x n test points over the domain (section V: 100 x 100 on the unit
square), in image layout: row-major with y as rows. Everything that turns an index into
a place, or a place into an index, starts from it: the shape, the extent (x_min, x_max,
y_min, y_max) that the circles, the routing and the recording draw in, the points
themselves, and the domain's corners for drawing random points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Extent = tuple[float, float, float, float]  # (x_min, x_max, y_min, y_max) of the grid


@dataclass(frozen=True)
class Grid:
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    nx: int
    ny: int

    @classmethod
    def square(cls, x_range: tuple[float, float], y_range: tuple[float, float], n: int) -> Grid:
        """The scenario's grid: `n` points a side."""
        return cls((float(x_range[0]), float(x_range[1])), (float(y_range[0]), float(y_range[1])),
                   n, n)

    @classmethod
    def of(cls, shape: tuple[int, int], extent: Extent) -> Grid:
        """The grid a recording describes by its shape (rows, columns) and extent."""
        return cls((extent[0], extent[1]), (extent[2], extent[3]), int(shape[1]), int(shape[0]))

    @property
    def shape(self) -> tuple[int, int]:
        return self.ny, self.nx

    @property
    def extent(self) -> Extent:
        return (*self.x_range, *self.y_range)

    @property
    def lo(self) -> np.ndarray:
        """The domain's lower-left corner."""
        return np.array([self.x_range[0], self.y_range[0]])

    @property
    def hi(self) -> np.ndarray:
        """The domain's upper-right corner."""
        return np.array([self.x_range[1], self.y_range[1]])

    @property
    def spacing(self) -> tuple[float, float]:
        """The distance between neighbouring nodes along x and along y."""
        return ((self.x_range[1] - self.x_range[0]) / (self.nx - 1),
                (self.y_range[1] - self.y_range[0]) / (self.ny - 1))

    def points(self) -> np.ndarray:
        """X_test, shape (ny * nx, 2), row-major with y as rows."""
        gx, gy = np.meshgrid(np.linspace(*self.x_range, self.nx),
                             np.linspace(*self.y_range, self.ny))
        return np.column_stack([gx.ravel(), gy.ravel()])

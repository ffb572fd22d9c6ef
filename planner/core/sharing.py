"""Sharing between agents within the communication radius R_c (section III-D).

Every agent publishes a `PeerMessage` after each step; a receiver applies it only if the
sender was within R_c of the receiver (the range gate is the receiver's job, so a
message that arrives from afar is ignored, as a radio would not have carried it).

Modes
-----
`none`: nothing is exchanged.

`data`: agents exchange the measurements they know (their own and those they were
given), each tagged (origin agent, sequence number), and each GP conditions on the union.
A measurement is applied once however often it arrives. This is the better mode: a GP
on the union is the exact posterior given everything both agents saw, and a
measurement costs three numbers on the link.

`average` (eq. 10): the mean vectors are averaged pairwise. Read literally, the
agent's next own GP update recomputes M from its own data and throws the average away,
so sharing would change nothing past the step it happens in. We keep it, as prior
knowledge: the averaged mean becomes the agent's GP prior mean m(x) (bilinear between
grid cells), and its own measurements are conditioned on top of it. So the neighbour's
knowledge persists where the agent has no data, and the agent's own data wins where it
has. (An earlier try kept the average as a fixed additive offset; it froze early,
poor estimates into the map and made the error worse than not sharing at all.) The
variance needs no such care: a GP's posterior variance does not depend on its prior
mean, so S stays the agent's own; the averaged S of eq. 10 is published for logging.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """One reading: taken by agent `origin` as its `seq`-th measurement at (x, y)."""

    origin: int
    seq: int
    x: float
    y: float
    value: float

    @property
    def key(self) -> tuple[int, int]:
        return (self.origin, self.seq)


@dataclass(frozen=True)
class PeerMessage:
    """What an agent tells its neighbours after a step."""

    sender: int
    step: int
    position: tuple[float, float]
    measurements: tuple[Measurement, ...] = ()
    mean: np.ndarray | None = None
    var: np.ndarray | None = None


def in_range(a: tuple[float, float] | np.ndarray, b: tuple[float, float] | np.ndarray,
             R_c: float) -> bool:
    """Whether two agents at a and b can talk: ||a - b|| <= R_c."""
    return bool(np.hypot(a[0] - b[0], a[1] - b[1]) <= R_c)


def average(mean_i: np.ndarray, var_i: np.ndarray, mean_j: np.ndarray, var_j: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 10: the pairwise average of two agents' mean and variance vectors."""
    return (mean_i + mean_j) / 2.0, np.maximum((var_i + var_j) / 2.0, 0.0)


def grid_interpolator(values: np.ndarray, shape: tuple[int, int],
                      extent: tuple[float, float, float, float]):
    """A function of points (m, 2) that is bilinear in `values` laid out on the test grid,
    and linear beyond its edges (as scipy's RegularGridInterpolator with fill_value=None).

    Written out rather than taken from scipy.interpolate, whose import alone costs about
    as much as a whole `gpht sim` of the paper; the cells are found as scipy finds them,
    so a point on a grid node gets that node's value exactly."""
    v = np.asarray(values, dtype=float).reshape(shape)
    xs = np.linspace(extent[0], extent[1], shape[1])
    ys = np.linspace(extent[2], extent[3], shape[0])

    def cell(axis: np.ndarray, q):
        i = np.minimum(np.maximum(np.searchsorted(axis, q) - 1, 0), len(axis) - 2)
        return i, (q - axis[i]) / (axis[i + 1] - axis[i])

    def bilinear(qx, qy):
        i, tx = cell(xs, qx)
        j, ty = cell(ys, qy)
        low = v[j, i] * (1 - tx) + v[j, i + 1] * tx
        high = v[j + 1, i] * (1 - tx) + v[j + 1, i + 1] * tx
        return low * (1 - ty) + high * ty

    def f(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float).reshape(-1, 2)
        if len(p) == 1:  # the GP asks for one point per measurement: numpy's scalars are
            # several times faster than its arrays of one, with the same arithmetic
            return np.array([bilinear(p[0, 0], p[0, 1])])
        return bilinear(p[:, 0], p[:, 1])

    return f

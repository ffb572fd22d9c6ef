"""Families of random truth fields, for results that hold on fields nobody tuned for.

`generate(family, index, domain_x, domain_y, seed)` draws field number `index` of a
family, from its own random stream (family name, seed, index), so that any field of a
family can be drawn again alone, on any machine: a scenario names one with
`[field] kind = "family"`, `family`, `index` and `family_seed`. The families:

* `sources`: 1-8 Gaussian point sources of random widths (0.02-0.2 of the side) and
  strengths over a random background (a `Sources` field);
* `grf`: a smooth Gaussian random field of random length scale (0.03-0.3 of the side),
  white noise filtered with a Gaussian, so its covariance is the squared exponential
  of eq. 2 with that length scale (a `GridField`);
* `ridges`: 1-3 narrow hot ridges along random segments (a `GridField`);
* `plumes`: 1-3 plumes, each from a point source down a random wind direction,
  widening and fading with distance (a `GridField`);
* `mixed`: the four above in turn (index 0 is `sources`, 1 `grf`, ...).

Every field is scaled so that the scenarios' threshold of 1 cuts off hot regions of a
moderate share of the domain. `Generated.length_scale` is the field's typical length
scale in domain units (for GRFs the true one), which the hyperparameter study uses.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from planner.scenario.fields import Field, GridField, Sources
from planner.scenario.geometry import project

FAMILIES = ("sources", "grf", "ridges", "plumes", "mixed")
GRID_CELLS = 160  # resolution of the generated grid fields, per side


@dataclass(frozen=True)
class Generated:
    """One generated field, what it is and the scale of its features."""

    family: str  # the family that drew it (for `mixed`: the one its index chose)
    field: Field
    length_scale: float  # domain units


def _rng(family: str, seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(family.encode()), seed, index])


def _cells(x: tuple[float, float], y: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The points of the generated grid, as (ny, nx) coordinate arrays (rows are y)."""
    return np.meshgrid(np.linspace(*x, GRID_CELLS), np.linspace(*y, GRID_CELLS))


def _sources(rng: np.random.Generator, x, y, side: float) -> Generated:
    k = int(rng.integers(1, 9))
    lo, hi = np.array([x[0], y[0]]), np.array([x[1], y[1]])
    widths = side * rng.uniform(0.02, 0.2, k)
    return Generated("sources", Sources(
        centers=lo + rng.random((k, 2)) * (hi - lo),
        strengths=rng.uniform(1.2, 3.0, k),
        widths=widths,
        background=float(rng.uniform(0.0, 0.5)),
    ), float(np.median(widths)))


def _grf(rng: np.random.Generator, x, y, side: float) -> Generated:
    from scipy.ndimage import gaussian_filter  # scipy.ndimage: only for grid families

    beta = side * float(np.exp(rng.uniform(np.log(0.03), np.log(0.3))))
    cell = side / (GRID_CELLS - 1)
    # White noise filtered with a Gaussian of sd s has covariance exp(-d^2 / (4 s^2)):
    # the SE kernel of length scale beta for s = beta / sqrt(2). Drawn on a wider grid
    # and cropped, so the domain's edges see no wrap-around.
    pad = int(np.ceil(3 * beta / cell))
    noise = rng.standard_normal((GRID_CELLS + 2 * pad,) * 2)
    z = gaussian_filter(noise, beta / np.sqrt(2) / cell, mode="wrap")[pad:-pad or None,
                                                                     pad:-pad or None]
    z = (z - z.mean()) / z.std()
    sd = float(rng.uniform(0.4, 1.0))
    # Threshold 1 about one standard deviation above the mean: ~16% of the domain hot.
    return Generated("grf", GridField(1.0 - sd + sd * z, x, y), beta)


def _ridges(rng: np.random.Generator, x, y, side: float) -> Generated:
    px, py = _cells(x, y)
    lo, hi = np.array([x[0], y[0]]), np.array([x[1], y[1]])
    values = np.full(px.shape, float(rng.uniform(0.0, 0.4)))
    widths = []
    for _ in range(int(rng.integers(1, 4))):
        a = lo + rng.random(2) * (hi - lo)
        angle = rng.uniform(0, np.pi)
        b = a + side * rng.uniform(0.3, 0.9) * np.array([np.cos(angle), np.sin(angle)])
        w = side * rng.uniform(0.02, 0.08)
        *_, dist = project(px, py, a[0], a[1], b[0], b[1])
        values += rng.uniform(1.3, 2.5) * np.exp(-dist**2 / (2 * w**2))
        widths.append(w)
    return Generated("ridges", GridField(values, x, y), float(np.median(widths)))


def _plumes(rng: np.random.Generator, x, y, side: float) -> Generated:
    px, py = _cells(x, y)
    lo, hi = np.array([x[0], y[0]]), np.array([x[1], y[1]])
    values = np.full(px.shape, float(rng.uniform(0.0, 0.4)))
    widths = []
    for _ in range(int(rng.integers(1, 4))):
        source = lo + rng.random(2) * (hi - lo)
        angle = rng.uniform(0, 2 * np.pi)
        length = side * rng.uniform(0.4, 1.0)
        end = source + length * np.array([np.cos(angle), np.sin(angle)])
        w0, spread = side * rng.uniform(0.01, 0.03), rng.uniform(0.05, 0.2)
        t, _, _, dist = project(px, py, source[0], source[1], end[0], end[1])
        # A Gaussian plume: narrow at the source, widening and fading downwind, with
        # the total across the plume kept as it widens.
        w = w0 + spread * t * length
        values += rng.uniform(1.5, 3.0) * (w0 / w) ** 0.5 * np.exp(-dist**2 / (2 * w**2))
        widths.append(w0 + 0.5 * spread * length)
    return Generated("plumes", GridField(values, x, y), float(np.median(widths)))


_DRAW = {"sources": _sources, "grf": _grf, "ridges": _ridges, "plumes": _plumes}


def generate(family: str, index: int, x: tuple[float, float] = (0.0, 1.0),
             y: tuple[float, float] = (0.0, 1.0), seed: int = 0) -> Generated:
    """Field `index` of `family` on the domain x by y (see the module's docstring)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown field family {family!r} (expected one of "
                         f"{', '.join(FAMILIES)})")
    if family == "mixed":
        family = tuple(_DRAW)[index % len(_DRAW)]
    side = min(x[1] - x[0], y[1] - y[0])
    return _DRAW[family](_rng(family, seed, index), tuple(x), tuple(y), side)

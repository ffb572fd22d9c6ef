"""The default run's recording in the real Rerun viewer: `rerun --screenshot-to` under
Xvfb with Mesa's software Vulkan (`planner.recording.rerun_shot`), at the last step.

The PNG is read back cell by cell from the blueprint's own shares: each agent's estimate
view shows a field (many colours, high contrast) that, at the last step, looks like the
truth beside it; every plot shows curves; the team view shows the measurements. Skips,
saying why, where Xvfb or the software Vulkan driver is missing (`make test` installs
them as root).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.recording import rerun_shot
from planner.recording.rerun_layout import RUN_KINDS

pytestmark = pytest.mark.flight

REPO = Path(__file__).resolve().parents[1]
SIZE = (1600, 1000)  # points; the viewer's shot is at 2 pixels per point
AGENTS = 4


def _cells(img: np.ndarray, n_plots: int) -> dict[str, tuple[slice, slice]]:
    """Pixel boxes of the views, from the shares in `planner.recording.rerun_layout.views`: the
    top bar and the collapsed time panel are about 3% of the height each."""
    h, w = img.shape[:2]
    top, bottom = int(0.035 * h), int(0.965 * h)
    left_w = w * 5 // 9
    cells: dict[str, tuple[slice, slice]] = {}
    row_h = (bottom - top) / AGENTS
    for i in range(AGENTS):
        for j, kind in enumerate(("estimate", "sigma", "truth")):
            cells[f"{i + 1} {kind}"] = (slice(int(top + i * row_h), int(top + (i + 1) * row_h)),
                                        slice(j * left_w // 3, (j + 1) * left_w // 3))
    right = slice(left_w, w)
    total = bottom - top
    team_end = top + total * 3 // 11
    plots_end = top + total * 9 // 11
    cells["team"] = (slice(top, team_end), right)
    rows = -(-n_plots // 2)
    for q in range(n_plots):
        r, c = divmod(q, 2)
        y0 = team_end + (plots_end - team_end) * r // rows
        y1 = team_end + (plots_end - team_end) * (r + 1) // rows
        last_alone = q == n_plots - 1 and n_plots % 2
        x0 = left_w if c == 0 else left_w + (w - left_w) // 2
        x1 = w if last_alone or c == 1 else left_w + (w - left_w) // 2
        cells[f"plot {q}"] = (slice(y0, y1), slice(x0, x1))
    return cells


def _inner(img: np.ndarray, box: tuple[slice, slice], keep: float = 0.5) -> np.ndarray:
    """The middle `keep` of a view, clear of its title bar and borders."""
    ys, xs = box
    dy, dx = (ys.stop - ys.start), (xs.stop - xs.start)
    my, mx = int(dy * (1 - keep) / 2), int(dx * (1 - keep) / 2)
    return img[ys.start + my + dy // 20: ys.stop - my, xs.start + mx: xs.stop - mx]


def _square(img: np.ndarray, box: tuple[slice, slice], side: int) -> np.ndarray:
    """A `side` x `side` crop at the middle of a map view (its image is centred, under
    a title bar), the same size for every map so that two can be compared."""
    ys, xs = box
    cy = (ys.start + ys.stop) // 2 + (ys.stop - ys.start) // 20
    cx = (xs.start + xs.stop) // 2
    return img[cy - side // 2: cy + side // 2, cx - side // 2: cx + side // 2]


def _field(px: np.ndarray) -> np.ndarray:
    """Pixels on the field's colormap: saturated, and not the red hot-region outline
    (the circles are white)."""
    a = px.astype(int)
    red = (a[..., 0] > a[..., 1] + 60) & (a[..., 0] > a[..., 2] + 60)
    return (a.max(axis=-1) - a.min(axis=-1) > 40) & ~red


def _coloured(px: np.ndarray) -> float:
    """Share of pixels with a saturated colour (curves, points), not grey or black."""
    rgb = px.reshape(-1, 3).astype(int)
    return float(np.mean(rgb.max(axis=1) - rgb.min(axis=1) > 60))


@pytest.fixture(scope="module")
def default_run(tmp_path_factory) -> Path:
    """`make run`'s run: `gpht run --config missions/paper.toml` (about a minute; a
    higher speed-up is slower, the planners falling behind the vehicles)."""
    reason = rerun_shot.missing()
    if reason:
        pytest.skip(f"no viewer screenshot possible here: {reason}; `make test` installs "
                    "xvfb and mesa-vulkan-drivers when run as root")
    out = tmp_path_factory.mktemp("default") / "run"
    r = subprocess.run([sys.executable, "-m", "planner.cli", "run", "--config",
                        str(REPO / "missions/paper.toml"), "--out", str(out)],
                       capture_output=True, text=True, timeout=400, cwd=REPO)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return out


@pytest.mark.long
@pytest.mark.timeout(600)
def test_default_run_in_the_real_viewer_at_its_last_step(default_run, tmp_path):
    from PIL import Image

    files = sorted(default_run.glob("*.rrd"))
    png = rerun_shot.shoot(files, tmp_path / "shot.png", size=SIZE)
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape[:2] == (2 * SIZE[1], 2 * SIZE[0])
    plots = RUN_KINDS["flight"]
    cells = _cells(img, len(plots))
    side = min(img.shape[0] // AGENTS, img.shape[1] * 5 // 27) // 2
    for i in range(1, AGENTS + 1):
        est = _square(img, cells[f"{i} estimate"], side).astype(float)
        truth = _square(img, cells[f"{i} truth"], side).astype(float)
        colours = len(np.unique(est.reshape(-1, 3).astype(np.uint8), axis=0))
        assert est.std() > 25 and colours > 200, f"agent {i}: no field in its estimate view"
        # At the last step the estimate is close to the truth (rmse ~0.1 of a range of 4;
        # corr 0.87-0.95 here, lower when the flight ran on a loaded machine); a shot taken
        # early in the viewer's autoplay shows a young estimate (corr ~0.5).
        # Compared where both show the colormap, not the overlays drawn on both.
        m = _field(est) & _field(truth)
        assert m.mean() > 0.5, f"agent {i}: overlays cover the estimate"
        corr = np.corrcoef(est.mean(axis=2)[m], truth.mean(axis=2)[m])[0, 1]
        assert corr > 0.8, f"agent {i}: estimate unlike the truth ({corr:.2f}): not the last step?"
        # Same colormap and range: where the values agree the colours do too (median RGB
        # difference 2 of 765 here). A viewer that drew a merged chunk of 100 estimate
        # images with its classes' colours squeezed (class k as 0.74 k) gave 41-88.
        colour = float(np.median(np.abs(est - truth).sum(axis=-1)[m]))
        assert colour < 20, f"agent {i}: estimate coloured unlike the truth ({colour:.0f})"
        sigma = _square(img, cells[f"{i} sigma"], side).astype(float)
        assert sigma.std() > 15, f"agent {i}: no sigma"
    for q, name in enumerate(plots):
        share = _coloured(_inner(img, cells[f"plot {q}"], keep=0.8))
        assert share > 0.002, f"plot {name}: empty ({share:.4f} coloured)"
    assert _coloured(_inner(img, cells["team"], keep=0.3)) > 0.02, "team view: no measurements"

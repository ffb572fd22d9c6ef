"""Readings geotagged by vehicle time survive a link that reorders, loses and repeats.

A 15-point mission, uploaded 10 points at a time (so topped up once in flight), is flown
by `gpht run` twice at once, on a clean link and through the stub's reordering link (delay
jitter 0-80 ms, 15% loss and 5% duplicates each way; the sensor streams at 5 Hz besides
the reading at each reached waypoint). Through the bad link the vehicle re-flies fewer
than 3 points, and the mission takes at most 1.5x the time it takes on the clean link
(both in simulated seconds, from the stub's own record).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sim_stub.testing import ctrl_c_able

# Its figure (points re-flown through a lossy, reordering link) moves with the machine's
# load: at speedup 5 beside the parallel tiers' workers it re-flew 1.1 points on average
# in 11 runs (3, a miss, once), against 0.3 in 3 runs alone. At 2.5 a late decision costs
# half the flight, and among the workers (at their nice 19) it re-flew 0, 0, 0 and 1
# points in 4 runs, each flight about 1.06x the clean one. Those runs flew 30 points in
# the default window of 20; 15 points in a window of 10 are topped up in flight as often
# (once), and fly in half the time. It still waits 100 s on its two vehicles, so it runs
# in the foreground lane beside the workers, handed out first (`long`), where it keeps
# none of them busy for half the suite.
pytestmark = [pytest.mark.flight, pytest.mark.long, pytest.mark.foreground]
SPEEDUP = 2.5

REPO = Path(__file__).resolve().parents[1]
SCENARIO = """
[scenario]
name = "reorder"
seed = 11
agents = 1
n_trn = 15
method = "gpht"
[domain]
grid = 40
[field]
kind = "paper"
[sharing]
mode = "none"
[vehicle]
sensor_rate_hz = 5.0
mission_window = 10
"""


def start(cfg: Path, out: Path, *faults: object) -> subprocess.Popen:
    """`gpht run` of `cfg` into `out`, through the stub's link faults."""
    return subprocess.Popen([sys.executable, "-m", "planner.cli", "run", "--config", str(cfg),
                             "--speedup", str(SPEEDUP), "--out", str(out), "--rerun", "off",
                             "--figures", "off",
                             *map(str, faults)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=REPO,
                            preexec_fn=ctrl_c_able)


def stop(p: subprocess.Popen) -> None:
    """Interrupt `p` if it still runs: `gpht run` then stops every process it started."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()


def finish(p: subprocess.Popen, out: Path) -> tuple[int, float, dict]:
    """(reached events the stub sent, mission seconds, summary) once `p` has ended."""
    try:
        output, _ = p.communicate(timeout=400)
    except subprocess.TimeoutExpired:
        stop(p)
        pytest.fail("gpht run did not finish")
    assert p.returncode == 0, output
    reached = [json.loads(ln) for ln in (out / "truth.jsonl").read_text().splitlines()
               if '"reached"' in ln]
    summary = json.loads((out / "summary.json").read_text())
    return len(reached), summary["team"]["mission_time_s"], summary


@pytest.mark.timeout(900)
def test_reordering_lossy_duplicating_link_refies_few_points(tmp_path):
    cfg = tmp_path / "reorder.toml"
    cfg.write_text(SCENARIO)
    # Both flights at once: each waits on its vehicle most of the time (about 0.3 of a
    # core between them), so neither loads the other's planner.
    clean_run = start(cfg, tmp_path / "clean")
    bad_run = start(cfg, tmp_path / "bad", "--jitter", 80, "--loss", 0.15, "--duplicate", 0.05)
    try:
        clean_reached, clean_time, clean = finish(clean_run, tmp_path / "clean")
        reached, mission_time, bad = finish(bad_run, tmp_path / "bad")
    finally:
        for p in (clean_run, bad_run):
            stop(p)
    assert clean["agents"][0]["measurements"] == 15
    assert bad["agents"][0]["measurements"] == 15
    # Each measurement point is reached once; each re-flight is one more reached event.
    # (Reached events of the clean link count the same points: the flight is the same.)
    assert clean_reached == 15
    refown = reached - 15
    assert refown < 3, f"{refown} points re-flown"
    assert mission_time <= 1.5 * clean_time, (mission_time, clean_time)

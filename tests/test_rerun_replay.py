"""Recording with Rerun and replaying the files: real .rrd files, strict mode, no mocks.

Log then replay gives back the same metrics in every sharing mode, bit for bit; a file
cut short (bytes off the end, or a writer killed with SIGKILL) replays up to its last
whole step; a tampered measurement is reported with its agent and step; `--rerun off`
writes nothing; rows are batched into few chunks; every plot of the blueprint has data;
the installed rerun-sdk is the release range the reader is tested on.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import Chunk, RrdReader

from planner.flight.simulate import simulate
from planner.recording import replay
from planner.recording.rerun_layout import FIELD_LEVELS, RUN_KINDS, value_colors, views
from planner.recording.rerun_log import (
    BATCH_STEPS,
    AgentLogger,
    RerunTarget,
    agent_file,
)
from planner.scenario import validate

pytestmark = pytest.mark.flight

REPO = Path(__file__).resolve().parents[1]
STEPS = 14


def scenario(mode: str = "average", agents: int = 3, method: str = "gpht"):
    # A large R_c so that agents meet within a few steps and sharing is exercised.
    return validate({
        "scenario": {"name": "tiny", "seed": 2, "agents": agents, "n_trn": STEPS,
                     "method": method},
        "domain": {"grid": 24}, "field": {"kind": "paper"},
        "sharing": {"mode": mode, "R_c": 0.6},
    })


def record(tmp: Path, s, run_id: str = "test-run"):
    target = RerunTarget(tmp, run_id, strict=True)
    rec = simulate(s, rerun=target)
    return rec, target


def gpht(capsys, *args) -> tuple[int, str, str]:
    """`gpht ARGS` in this process (as the console script runs it): status, out, err."""
    from planner.cli import main

    capsys.readouterr()
    status = main([str(a) for a in args])
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.mark.parametrize("mode", ["none", "data", "average"])
def test_log_then_replay_gives_the_same_metrics(tmp_path, mode):
    rec, _ = record(tmp_path, scenario(mode))
    run = replay.load([tmp_path])
    r = replay.replay(run)
    assert r.mismatches == []
    assert r.checked == 3 * STEPS and set(r.steps.values()) == {STEPS - 1}
    assert r.record.team() == rec.team()
    for live, again in zip(rec.agents, r.record.agents, strict=True):
        assert again.agent == live.agent
        np.testing.assert_array_equal(again.rmse, live.rmse)
        np.testing.assert_array_equal(again.mean, live.mean)
        np.testing.assert_array_equal(again.executed, live.executed)
        np.testing.assert_array_equal(again.initial_plan, live.initial_plan)
        np.testing.assert_allclose(again.circles, live.circles)
    if mode != "none":
        assert rec.team()["peers_met"] > 0
    priors = sum(row.get("prior_mean") is not None
                 for a in run.agents.values() for row in a.rows.values())
    assert (priors > 0) == (mode == "average")


def test_one_file_sim_replays_like_a_folder_and_holds_a_blueprint(tmp_path):
    rec, _ = record(tmp_path / "one.rrd", scenario("data"))
    assert [p.name for p in tmp_path.iterdir()] == ["one.rrd"]
    reader = RrdReader(tmp_path / "one.rrd")
    assert [s.recording_id for s in reader.recordings()] == ["test-run"]
    assert reader.blueprints()
    r = replay.replay(replay.load([tmp_path / "one.rrd"]))
    assert r.mismatches == [] and r.record.team() == rec.team()


def test_rows_are_batched_into_few_chunks(tmp_path):
    record(tmp_path, scenario("data", agents=2))
    chunks = RrdReader(agent_file(tmp_path, 1)).stream().to_chunks()
    # Per entity and column set: rerun leaves out an empty component (no circles yet),
    # so the step that first has one starts a chunk of its own.
    per_entity: dict[tuple[str, tuple[str, ...]], int] = {}
    for c in chunks:
        if not c.is_static:
            key = (c.entity_path, tuple(c.to_record_batch().schema.names[1:]))
            per_entity[key] = per_entity.get(key, 0) + 1
    batches = -(-STEPS // BATCH_STEPS)
    paths = {e for e, _ in per_entity}
    assert "/agents/1/estimate" in paths and "/metrics/rmse/1" in paths
    # one chunk per entity and batch, not one per step
    assert max(per_entity.values()) <= batches + 1 < STEPS


def test_every_plot_and_map_of_the_blueprint_has_data(tmp_path):
    record(tmp_path, scenario("average"))
    paths = {c.entity_path for f in replay.run_files([tmp_path])
             for c in replay.read_chunks(f)}
    bp = views([1, 2, 3], "sim")

    def leaves(node):
        kids = getattr(node, "contents", None)
        if isinstance(kids, (list, tuple)) and kids and not isinstance(kids[0], str):
            assert all(leaves(k) for k in kids)  # no container without views: no empty cell
            return [v for k in kids for v in leaves(k)]
        return [node]

    found = leaves(bp)
    plots = [v for v in found if type(v).__name__ == "TimeSeriesView"]
    assert len(plots) == len(RUN_KINDS["sim"])
    for v in plots:
        origin = str(v.origin)
        assert any(p.startswith(origin + "/") for p in paths), origin
    maps = [v for v in found if type(v).__name__ == "Spatial2DView"]
    assert len(maps) == 3 * 3 + 1
    for i in (1, 2, 3):
        for leaf in ("estimate", "sigma", "hot", "circles", "position", "trail",
                     "measurements"):
            assert f"/agents/{i}/{leaf}" in paths



@pytest.mark.parametrize("colormap", ["viridis", "magma"])
def test_field_colours_are_matplotlibs(colormap):
    """The recording's colours (OpenCV's tables) are matplotlib's colormap, to a unit,
    across and beyond the range (clipped there)."""
    from matplotlib import colormaps

    values = np.linspace(-1.0, 3.0, 4001)
    ours = value_colors(values, (0.0, 2.0), colormap).astype(int)
    theirs = (colormaps[colormap](np.clip(values / 2.0, 0.0, 1.0))[:, :3] * 255).astype(int)
    assert ours.shape == (4001, 3) and np.abs(ours - theirs).max() <= 1

def test_estimate_is_a_field_image_whose_tooltip_names_the_field(tmp_path):
    """The estimate and the truth: colour classes on viridis over the field's range,
    labelled `field VALUE` (the viewer's tooltip), decoding to within half a class."""
    from matplotlib import colormaps

    rec, _ = record(tmp_path, scenario("none", agents=1))
    chunks = RrdReader(agent_file(tmp_path, 1)).stream().to_chunks()
    parts = [c.to_record_batch() for c in chunks if c.entity_path == "/agents/1/estimate"]
    image = next(b for b in parts if "SegmentationImage:buffer" in b.schema.names)
    assert not any("DepthImage:buffer" in b.schema.names for b in parts)
    fmt = image.column("SegmentationImage:format")[0].values[0].as_py()
    assert (fmt["width"], fmt["height"]) == (24, 24)
    context = next(b for b in parts if "AnnotationContext:context" in b.schema.names)
    classes = context.column("AnnotationContext:context")[0].values.to_pylist()[0]
    lo, hi = next(b for b in parts if "GphtScale:range" in b.schema.names) \
        .column("GphtScale:range")[0].values.to_pylist()
    assert lo < hi and len(classes) == FIELD_LEVELS
    last = classes[-1]["class_description"]["info"]
    assert last["label"] == f"field {hi:.4g}"
    rgba = last["color"]  # packed 0xRRGGBBAA
    expect = np.round(np.array(colormaps["viridis"](1.0)[:3]) * 255)
    assert np.allclose([(rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255],
                       expect, atol=1)
    # What the viewer shows is the estimate to half a class of its range.
    log = replay.load([agent_file(tmp_path, 1)]).agents[1]
    shown = log.estimate(log.last_whole_step())
    assert shown is not None and np.ptp(shown) > 0.1 * (hi - lo)
    half = 0.5 * (hi - lo) / (FIELD_LEVELS - 1)
    assert np.max(np.abs(np.clip(rec.agents[0].mean, lo, hi) - shown)) <= half + 1e-9


def test_installed_rerun_is_the_release_range_the_reader_is_tested_on(tmp_path):
    import re
    import tomllib

    record(tmp_path, scenario("none", agents=1))
    (lo_major, lo_minor), (hi_major, hi_minor) = replay.TESTED_RERUN
    written = replay.writer_version(agent_file(tmp_path, 1))
    installed = tuple(int(v) for v in rr.__version__.split(".")[:2])
    for version in (written[:2], installed):
        assert (lo_major, lo_minor) <= version < (hi_major, hi_minor), (
            f"rerun-sdk {version} writes files the replay reader was not tested on; "
            "test replay on it and widen TESTED_RERUN and the pin in pyproject.toml")
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    pin = next(d for d in deps if d.startswith("rerun-sdk"))
    bounds = dict(re.findall(r"(>=|<)\s*([\d.]+)", pin))
    assert tuple(map(int, bounds[">="].split(".")[:2])) == (lo_major, lo_minor)
    assert tuple(map(int, bounds["<"].split(".")[:2])) == (hi_major, hi_minor)


def _cut(src: Path, dst: Path, keep: int) -> Path:
    dst.write_bytes(src.read_bytes()[:keep])
    return dst


def _planner_like(folder: Path, steps: int, keep_as_written: Path | None = None) -> list[float]:
    """Drive one agent as a planner process does, flushing after every step (so each
    step is its own chunks in the file); returns the rmse after each step.
    `keep_as_written`: where to copy the file as it stands before closing merges it."""
    from planner.core import metrics
    from planner.core.agent import AgentConfig, new_agent, step
    from planner.recording.rerun_log import WorldLogger
    from planner.scenario import field_of, homes, initial_plans

    s = scenario("none", agents=1)
    g = field_of(s)
    truth = g(s.test_points())
    with WorldLogger.open(folder, "planner", agents=[1], strict=True) as w:
        w.log_truth(truth, (24, 24))
    a = new_agent(AgentConfig.from_scenario(s, 1), initial_plans(s)[0], homes(s)[0])
    rmse = []
    with AgentLogger.open(folder, "planner", a.config, strict=True) as log:
        log.log_start(a)
        for k in range(steps):
            p = a.plan[0]
            log.log_step(a, step(a, p, float(g(p))), sim_time=2.0 * k)
            log.flush()
            rmse.append(metrics.rmse(truth, a.mean))
        if keep_as_written is not None:
            keep_as_written.write_bytes(agent_file(folder, 1).read_bytes())
    return rmse


def test_truncated_file_replays_up_to_its_last_whole_step(tmp_path):
    # The file as a planner writes it, one step at a time: what a killed one leaves.
    src = tmp_path / "as-written.rrd"
    rmse = _planner_like(tmp_path / "run", STEPS, keep_as_written=src)
    size = src.stat().st_size
    lasts = []
    # (the first part of the file is static: the config, the colour classes, the plan)
    for frac in (0.45, 0.55, 0.7, 0.9, 0.999):
        cut = _cut(src, tmp_path / f"cut-{frac}.rrd", int(size * frac))
        r = replay.replay(replay.load([cut, tmp_path / "run" / "world.rrd"]))
        last = r.last_whole[1]
        assert r.mismatches == [] and r.steps[1] == last
        np.testing.assert_array_equal(r.record.agents[0].rmse, rmse[: last + 1])
        lasts.append(last)
    # later cuts keep more; early ones lose steps; cutting the footer costs at most one
    assert lasts == sorted(lasts) and 0 < lasts[0] < STEPS - 2 <= lasts[-1]


def test_a_planner_file_is_merged_into_few_chunks_when_it_closes(tmp_path):
    """A planner flushes every step (one chunk per entity per step); closing merges its
    file, which then replays the same steps and keeps its blueprint."""
    written = tmp_path / "as-written.rrd"
    rmse = _planner_like(tmp_path / "run", STEPS, keep_as_written=written)
    merged = agent_file(tmp_path / "run", 1)

    def temporal_chunks(path: Path) -> dict[str, int]:
        per: dict[str, int] = {}
        for c in RrdReader(path).stream().to_chunks():
            if not c.is_static:
                per[c.entity_path] = per.get(c.entity_path, 0) + 1
        return per

    assert max(temporal_chunks(written).values()) >= STEPS - 1
    assert max(temporal_chunks(merged).values()) <= 3 < STEPS
    assert merged.stat().st_size < 0.7 * written.stat().st_size
    assert RrdReader(merged).blueprints()
    assert not list((tmp_path / "run").glob("*.part"))
    r = replay.replay(replay.load([tmp_path / "run"]))
    assert r.mismatches == [] and r.last_whole[1] == STEPS - 1
    np.testing.assert_array_equal(r.record.agents[0].rmse, rmse)


def test_truncated_simulator_recording_still_reads(tmp_path):
    # The simulator does not flush per step, so many steps share a chunk; a cut file
    # either replays a prefix or says that nothing whole is left, never a traceback.
    rec, _ = record(tmp_path / "run", scenario("none", agents=1))
    src = agent_file(tmp_path / "run", 1)
    cut = _cut(src, tmp_path / "cut.rrd", int(src.stat().st_size * 0.999))
    try:
        r = replay.replay(replay.load([cut, tmp_path / "run" / "world.rrd"]))
    except replay.ReplayError as exc:
        assert "no agent has a whole step" in str(exc)
    else:
        last = r.last_whole[1]
        np.testing.assert_array_equal(r.record.agents[0].rmse, rec.agents[0].rmse[: last + 1])


def test_file_of_a_killed_writer_replays(tmp_path):
    # A planner-like process: logs 6 steps, flushes, then waits to be killed (no footer).
    child = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        import numpy as np
        from planner.core.agent import AgentConfig, new_agent, step
        from planner.recording.rerun_log import AgentLogger, WorldLogger
        from planner.scenario import field_of, homes, initial_plans, validate
        s = validate({{"scenario": {{"agents": 1, "n_trn": 20, "seed": 4}},
                       "domain": {{"grid": 20}}}})
        g = field_of(s)
        folder = Path({str(tmp_path)!r})
        with WorldLogger.open(folder, "killed", agents=[1], strict=True) as w:
            w.log_truth(g(s.test_points()), (20, 20))
        a = new_agent(AgentConfig.from_scenario(s, 1), initial_plans(s)[0], homes(s)[0])
        log = AgentLogger.open(folder, "killed", a.config, strict=True)
        log.log_start(a)
        for k in range(6):
            p = a.plan[0]
            log.log_step(a, step(a, p, float(g(p))), sim_time=float(k))
        log.flush()
        print("flushed", flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", child], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "flushed", proc.stderr.read()
    finally:
        proc.kill()
        proc.wait(timeout=10)
    f = agent_file(tmp_path, 1)
    assert f.read_bytes()[-8:-4] != b"FOOT"  # no footer was written
    r = replay.replay(replay.load([tmp_path]))
    assert r.mismatches == [] and r.last_whole[1] == 5 and r.has_truth


def _tamper(src: Path, dst: Path, entity: str, step: int, run_id: str) -> None:
    """Rewrite `src` into `dst` with the first measurement value of the gp row at `step`
    changed by 1e-6."""
    chunks = []
    name = "GphtStep:value"
    for c in RrdReader(src).stream().to_chunks():
        b = c.to_record_batch()
        if c.entity_path == entity and step in b.column("step").to_pylist():
            row = b.column("step").to_pylist().index(step)
            i = b.schema.get_field_index(name)
            cells = b.column(i).to_pylist()
            cells[row] = [cells[row][0] + 1e-6, *cells[row][1:]]
            b = b.set_column(i, b.schema.field(i), pa.array(cells, type=b.column(i).type))
            c = Chunk.from_record_batch(b, entity_path=entity)[0]
        chunks.append(c)
    rec = rr.RecordingStream("gpht", recording_id=run_id, send_properties=False)
    rec.save(dst)
    rec.send_chunks(chunks)
    rec.disconnect()


def test_tampered_measurement_is_reported_with_agent_and_step(tmp_path, capsys):
    record(tmp_path / "run", scenario("data", agents=2))
    files = [tmp_path / "run" / "world.rrd", agent_file(tmp_path / "run", 1),
             tmp_path / "agent-2-tampered.rrd"]
    _tamper(agent_file(tmp_path / "run", 2), files[2], "/agents/2/gp", 6, "test-run")
    r = replay.replay(replay.load(files))
    assert [(m.agent, m.step) for m in r.mismatches] == [(2, 6)]
    # against the rounded image the difference is below its step: the digest caught it
    assert r.mismatches[0].max_diff < 0.01

    status, _, err = gpht(capsys, "replay", *files, "--out", tmp_path / "figs")
    assert status == 3, err
    assert "agent 2 step 6" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "figs").exists()


def test_cli_sim_records_and_replay_prints_the_same_table(tmp_path, small_config, capsys):
    run_dir = tmp_path / "runs" / "one"
    status, sim_out, err = gpht(capsys, "sim", "--config", small_config, "--rerun", run_dir)
    assert status == 0, err
    assert {p.name for p in run_dir.glob("*.rrd")} == {"world.rrd", "agent-1.rrd",
                                                        "agent-2.rrd"}
    status, rep_out, err = gpht(capsys, "replay", run_dir)
    assert status == 0, err
    table = lambda text: [ln for ln in text.splitlines() if ln.startswith(("│", "┃"))]  # noqa: E731
    assert table(rep_out) and table(rep_out) == table(sim_out)
    assert len(list((run_dir / "replay").glob("fig*.png"))) == 5
    assert (run_dir / "replay" / "summary.json").exists()

    status, early, err = gpht(capsys, "replay", run_dir, "--step", 4, "--out", tmp_path / "early")
    assert status == 0, err
    assert "step 4" in early and (tmp_path / "early" / "fig5_error_per_step.png").exists()


def test_cli_rerun_to_one_file(tmp_path, small_config, capsys):
    out = tmp_path / "one.rrd"
    status, _, err = gpht(capsys, "sim", "--config", small_config, "--rerun", out)
    assert status == 0, err
    assert [p.name for p in tmp_path.iterdir() if p.name != "small.toml"] == ["one.rrd"]
    r = replay.replay(replay.load([out]))
    assert r.mismatches == [] and len(r.record.agents) == 2


def test_rerun_off_writes_nothing_and_never_loads_rerun(tmp_path, small_config, capsys,
                                                        monkeypatch):
    before = set(tmp_path.rglob("*"))
    monkeypatch.chdir(tmp_path)
    status, _, err = gpht(capsys, "sim", "--config", small_config, "--rerun", "off")
    assert status == 0, err
    assert set(tmp_path.rglob("*")) == before
    probe = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        import sys
        from planner.scenario import load
        from planner.flight.simulate import simulate
        from planner.recording.rerun_log import AgentLogger
        from planner.core.agent import AgentConfig
        s = load({str(small_config)!r})
        simulate(s)
        log = AgentLogger.open({str(tmp_path)!r}, "x", AgentConfig.from_scenario(s, 1),
                               enabled=False)
        log.log_event("upload", "nothing"); log.close()
        print("rerun" in sys.modules)
    """)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert probe.stdout.strip() == "False", probe.stderr
    assert set(tmp_path.rglob("*")) == before


def test_strict_mode_turns_a_malformed_log_call_into_an_error(tmp_path):
    s = scenario("none", agents=1)
    from planner.core.agent import AgentConfig

    log = AgentLogger.open(tmp_path, "strict", AgentConfig.from_scenario(s, 1), strict=True)
    with pytest.raises(Exception):  # noqa: B017 - rerun raises its own error types
        log._log("/agents/1/bad", rr.Points2D(positions=[[1.0, 2.0, 3.0]]))
    log.close()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_rerun_connect_tees_to_a_viewer_and_the_stream_replays(tmp_path):
    import os
    import shutil
    import signal
    import socket
    import time

    try:  # the viewer binary itself: killing the `rerun` wrapper script would orphan it
        import rerun_cli

        exe = str(Path(rerun_cli.__file__).parent / "rerun")
    except ImportError:
        exe = shutil.which("rerun")
    if exe is None or not Path(exe).exists():
        pytest.skip("no rerun executable")
    port = _free_port()
    received = tmp_path / "viewer.rrd"
    # A viewer stand-in: rerun's gRPC server saving what it receives, no window.
    server = subprocess.Popen([exe, "--port", str(port), "--save", str(received)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 15
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "rerun server did not start"
                time.sleep(0.1)
        target = RerunTarget(tmp_path / "run", "live", f"rerun+http://127.0.0.1:{port}/proxy",
                             strict=True)
        rec = simulate(scenario("data", agents=2), rerun=target)
        time.sleep(0.5)
    finally:
        os.kill(server.pid, signal.SIGINT)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    for files in ([tmp_path / "run"], [received]):
        r = replay.replay(replay.load(files))
        assert r.mismatches == [] and r.record.team() == rec.team()
    # the viewer got the same blueprint as the files hold
    live, stored = (_views(RrdReader(f)) for f in (received, agent_file(tmp_path / "run", 1)))
    assert live == stored and "agent 1: estimate" in live and "rmse [field units]" in live


def _views(reader) -> set[str]:
    """The view names of the blueprints in a file."""
    names = set()
    for bp in reader.blueprints():
        for c in reader.stream(store=bp).to_chunks():
            b = c.to_record_batch()
            if "ViewBlueprint:display_name" in b.schema.names:
                names.update(v for v in b.column("ViewBlueprint:display_name").to_pylist()
                             for v in (v or []))
    return names


def test_rerun_connect_to_no_viewer_is_a_one_line_error(tmp_path, small_config, capsys):
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    status, _, err = gpht(capsys, "sim", "--config", small_config, "--rerun", tmp_path / "run",
                          "--rerun-connect", url)
    assert status == 1 and "no viewer at" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_a_restarted_planner_writes_a_segment_that_replays_on(tmp_path):
    from planner.core import metrics
    from planner.core.agent import AgentConfig, new_agent, step
    from planner.scenario import field_of, homes, initial_plans

    s = scenario("none", agents=1)
    g = field_of(s)
    truth = g(s.test_points())
    a = new_agent(AgentConfig.from_scenario(s, 1), initial_plans(s)[0], homes(s)[0])
    rmse = []
    for first, last in ((0, 8), (8, STEPS)):  # the second logger is the restarted process
        with AgentLogger.open(tmp_path, "resumed", a.config, strict=True) as log:
            if first == 0:
                log.log_start(a)
            for _ in range(first, last):
                p = a.plan[0]
                log.log_step(a, step(a, p, float(g(p))))
                rmse.append(metrics.rmse(truth, a.mean))
    assert agent_file(tmp_path, 1).exists() and agent_file(tmp_path, 1, 1).exists()
    from planner.recording.rerun_log import WorldLogger

    with WorldLogger.open(tmp_path, "resumed", agents=[1], strict=True) as w:
        w.log_truth(truth, (24, 24))
    r = replay.replay(replay.load([tmp_path]))
    assert r.mismatches == [] and r.last_whole[1] == STEPS - 1
    np.testing.assert_array_equal(r.record.agents[0].rmse, rmse)
    assert len(r.record.agents[0].executed) == STEPS


def _events(files: list[Path]) -> list[str]:
    return [body for f in files for c in replay.read_chunks(f) if c.entity_path.startswith(
        "/events/") for body in c.to_record_batch().column("TextLog:text").to_pylist()
        for body in (body or [])]


def test_events_name_their_agent_and_have_one_wording_per_kind(tmp_path):
    from planner.core.agent import AgentConfig

    record(tmp_path / "sim", scenario("data"))
    bodies = _events(replay.run_files([tmp_path / "sim"]))
    peers = [b for b in bodies if "peers:" in b]
    assert peers and all(b.startswith("agent ") and "peers: met agent(s) " in b for b in peers)
    # A driver reporting a step's events itself (the planner does, to its store) does not
    # put a second wording in the recording; its other events go in.
    cfg = AgentConfig.from_scenario(scenario("none", agents=1), 1)
    with AgentLogger.open(tmp_path / "plan", "p", cfg, strict=True) as log:
        log.log_event("peers", "met 2", step=0)
        log.log_event("upload", "initial: 14 waypoints", step=0)
    assert _events([agent_file(tmp_path / "plan", 1)]) == ["agent 1  upload: initial: 14 waypoints"]

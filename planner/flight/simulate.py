"""The offline multi-agent experiment of section V: every agent flies straight to each
planned point and reads the true field there, exactly (Assumption 4) or with Gaussian
noise of sd `vehicle.sensor_noise`, as the stub's sensor does. Errors and inside counts
are always scored against the true field, never the readings. Method `safe`
flies through the via-points of its routed leg first (`AgentState.route`); the flown
path of every agent is kept, and its exposure (`planner.core.exposure`) recorded. A
method that senses on the way (`safe-sense`) also reads the field along each leg at the
sensor's streaming rate (`vehicle.sensor_rate_hz`), as the stub's sensor streams, and
hands each reading to `planner.core.agent.sense` (`fly_leg`).

`simulate(scenario, method)` runs Algorithm 1 for all agents in lock step and records
per-step metrics against the truth. Agents hear the messages their neighbours published
at the previous step, as they would over a radio during the next leg.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from planner.core import exposure, metrics
from planner.core.agent import MAX_TURNS, AgentConfig, AgentState, new_agent, sense, step
from planner.core.record import AgentRecord, RunRecord
from planner.scenario import Scenario, field_of, homes, initial_plans
from planner.scenario.fields import Field
from vehicle_io.geodesy import GeoFrame

if TYPE_CHECKING:  # the recorder's module loads only when a run records
    from planner.recording.rerun_log import RerunTarget


def fly_leg(state: AgentState, g: Field, spacing: float, read: Callable[[float], float],
            path: list[np.ndarray]) -> None:
    """Fly `state`'s next leg (its route's via-points, then plan[0]) reading the field
    every `spacing` domain units on the way, and append its vertices to `path`. Each
    reading goes to `sense`; when the plan or the route changes, the vehicle turns
    where it read and flies the new leg from there. `read` adds the sensor's noise."""
    turns = 0
    while True:
        leg = np.vstack([state.position[None], state.route.reshape(-1, 2), state.plan[:1]])
        turned = False
        for a, b in zip(leg[:-1], leg[1:], strict=True):
            length = float(np.linalg.norm(b - a))
            if turns < MAX_TURNS and length > spacing:
                samples = a + np.arange(1, int(length / spacing) + 1)[:, None] * (
                    (b - a) * (spacing / length))
                for p, v in zip(samples, g(samples), strict=True):
                    if sense(state, p, read(float(v))):
                        path.append(p)
                        turns += 1
                        turned = True
                        break
                if turned:
                    break
            path.append(b)
        if not turned:
            return


def simulate(
    s: Scenario,
    method: str | None = None,
    progress: Callable[[int], None] | None = None,
    keep_states: bool = False,
    rerun: RerunTarget | None = None,
) -> RunRecord:
    """Run the scenario offline with `method` (default: the scenario's); with `rerun`,
    record it as a run's processes would (`planner.recording.rerun_log.FleetRecorder`)."""
    method = method or s.scenario.method
    g = field_of(s)
    truth = g(s.test_points())
    plans = initial_plans(s)
    starts = homes(s)
    n_agents, n_trn = plans.shape[:2]
    agents = [
        new_agent(AgentConfig.from_scenario(s, i + 1, method), plans[i], starts[i])
        for i in range(n_agents)
    ]
    rmse = np.zeros((n_agents, n_trn))
    l2 = np.zeros((n_agents, n_trn))
    values = np.zeros((n_agents, n_trn))
    recorder = None
    if rerun is not None:  # imported here so that a run without recording never loads rerun
        from planner.recording.rerun_log import FleetRecorder

        recorder = FleetRecorder(
            rerun, name=s.scenario.name, method=method, seed=s.scenario.seed,
            states=agents, truth=truth, speed_m_s=s.vehicle.speed_m_s,
            metres_per_unit=GeoFrame.from_scenario(s).metres_per_unit,
            field=g)
    noise_sd = s.vehicle.sensor_noise
    # One stream per agent, drawn in step order: every method sees the same noise at
    # its k-th reading, so methods are compared on the same sensor.
    noise = [np.random.default_rng([s.scenario.seed, i + 1, 5]) for i in range(n_agents)]
    paths: list[list[np.ndarray]] = [[a.position.copy()] for a in agents]
    mpu = GeoFrame.from_scenario(s).metres_per_unit
    rate = s.vehicle.sensor_rate_hz
    spacing = s.vehicle.speed_m_s / rate / mpu if rate > 0 else 0.0
    # Streamed readings draw their noise from streams of their own, so that the k-th
    # measurement's noise is the same whether or not a method senses on the way.
    stream = [np.random.default_rng([s.scenario.seed, i + 1, 7]) for i in range(n_agents)]
    inbox: list = []
    for t in range(n_trn):
        outbox = []
        for i, a in enumerate(agents):
            leg_start = len(paths[i]) - 1
            if a.safety is not None and spacing > 0:
                rng = stream[i]
                fly_leg(a, g, spacing, lambda v, rng=rng: v + noise_sd * rng.standard_normal()
                        if noise_sd else v, paths[i])
            else:
                paths[i].extend([*a.route, a.plan[0]])
            point = a.plan[0]
            value = float(g(point))
            reading = value + noise_sd * noise[i].standard_normal() if noise_sd else value
            result = step(a, point, reading, inbox)
            outbox.append(result.outbox)
            values[i, t] = value
            rmse[i, t] = metrics.rmse(truth, a.mean, a.config.scored)
            l2[i, t] = metrics.l2_error(truth, a.mean, a.config.scored)
            if recorder:
                recorder.log_step(i, a, result, true_value=value, rmse=rmse[i, t],
                                  l2_error=l2[i, t], leg=np.array(paths[i][leg_start:]))
        inbox = outbox
        if progress:
            progress(t + 1)
    cfg = agents[0].config
    flown = [np.array(p) for p in paths]
    step_len = exposure.leg_step(cfg.extent)
    exp = [exposure.polyline(g, p, cfg.threshold, mpu, s.vehicle.speed_m_s, step_len)
           for p in flown]
    records = [
        AgentRecord(
            agent=a.config.agent, initial_plan=plans[i], executed=np.array(a.executed),
            values=values[i], rmse=rmse[i], l2=l2[i], mean=a.mean.copy(), var=a.var.copy(),
            circles=a.circles, relocations=a.relocations,
            extra={"rmse_hot": metrics.rmse_hot(truth, a.mean, cfg.threshold, cfg.scored),
                   "peers_met": a.peers_met, "relocation_failures": a.relocation_failures,
                   **exp[i].as_dict(), "order_changes": a.order_changes,
                   "detours": a.detours,
                   # learned hyperparameters, as the last refit left them
                   **({"alpha": a.gp.alpha, "beta": a.gp.beta, "noise": a.gp.noise,
                       "refits": len(a.hypers)} if cfg.learn == "ml2" else {})},
            path=flown[i],
        )
        for i, a in enumerate(agents)
    ]
    if recorder:
        recorder.close([r.extra for r in records])
    return RunRecord(
        method=method, seed=s.scenario.seed, threshold=cfg.threshold, extent=cfg.extent,
        grid_shape=cfg.grid_shape, truth=truth, agents=records,
        states=agents if keep_states else None, scored=cfg.scored,
    )

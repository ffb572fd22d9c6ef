"""One agent's part of Algorithm 1, as a step function shared by every driver.

`AgentState` is everything an agent knows; `step(state, point, value, inbox)` takes one
measurement (and whatever peers sent since the last step), and runs the rest of the
loop body: GP update, high-intensity map (eq. 8), circles (eq. 9), relocation of the
remaining plan (III-C), sharing (III-D). With `learn = "ml2"` the GP's hyperparameters
are fitted again every `refit_every` measurements, after sharing (`planner.core.learn`).
Method `safe` replaces the relocation by `planner.core.safe.replan` (unsafe set by the GP's
upper bound, nearest-safe moves, a short visiting order and a routed next leg in
`state.route`; see that module). The offline
simulator (`planner.flight.simulate`) and the MAVLink planner process call this same function.

The step does no I/O, reads no clock and draws randomness only from the scenario seed,
agent and step, so the same state and inputs always give the same result. It updates
the state in place rather than returning a copy, because copying the GP's
n x n_test factor every step would cost more than the step itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.core import hotspots, nofly
from planner.core.gp import IncrementalGP
from planner.core.methods import method_of
from planner.core.sharing import Measurement, PeerMessage, average, grid_interpolator, in_range
from planner.scenario import GP, Hotspots, Scenario
from planner.scenario.grid import Extent


@dataclass(frozen=True)
class AgentConfig:
    """The scenario values one agent needs, with the paper's names."""

    agent: int
    # gp (no avoidance) | gpht (the paper's method) | safe (planner.core.safe), or one of
    # their ablations (planner.core.methods)
    method: str
    seed: int
    test_points: np.ndarray
    grid_shape: tuple[int, int]
    extent: Extent
    alpha: float
    beta: float
    noise: float
    threshold: float
    r_min: float
    r_max: float
    sensitivity: float
    max_tries: int
    sharing: str
    R_c: float
    # `safe`: the unsafe set is mu + kappa sigma > threshold. Defaults: the schema's.
    kappa: float = Hotspots.kappa
    # `safe-sense`: a reading streamed on the way above sentinel x threshold (`sense`)
    sentinel: float = Hotspots.sentinel
    # Learned hyperparameters (planner.core.learn): "none" keeps alpha, beta, noise fixed.
    learn: str = GP.learn
    refit_every: int = GP.refit_every
    restarts: int = GP.restarts
    alpha_bounds: tuple[float, float] = GP.alpha_bounds
    # what the loader derives for the unit square: the schema's default is [0.01, 1]
    # of the domain's side
    beta_bounds: tuple[float, float] = (0.01, 1.0)
    noise_bounds: tuple[float, float] = GP.noise_bounds
    # A survey area (planner.scenario.area): `forbidden`, the planning mask (an image,
    # rows = y: off the area or in a no-fly zone, grown by a margin; planner.core.nofly),
    # and `scored`, the test-grid nodes (flat) that RMSE and the hot-region map count.
    # `core`, the cells the zones and the outside touch themselves, without the margin:
    # what a leg that has to cross the margin still keeps off (`nofly.detour`).
    # None: the whole domain.
    forbidden: np.ndarray | None = None
    scored: np.ndarray | None = None
    core: np.ndarray | None = None

    @classmethod
    def from_scenario(cls, s: Scenario, agent: int, method: str | None = None) -> AgentConfig:
        grid = s.grid
        area = s.area
        outside = None if area is None else area.forbidden_mask(grid)
        # Planning keeps off every cell a zone touches, however small the zone (the
        # nodes within half a cell's diagonal of one), and as far again as a vehicle
        # overshoots a turn, v^2 / 2a (a survey area's domain is in metres).
        v, gp, h = s.vehicle, s.gp, s.hotspots
        half_diagonal = 0.5 * float(np.hypot(*grid.spacing))
        core = None if area is None else area.forbidden_mask(grid, margin_m=half_diagonal)
        touched = None if area is None else area.forbidden_mask(
            grid, margin_m=half_diagonal + v.speed_m_s ** 2 / (2.0 * v.accel_m_s2))
        assert gp.beta_bounds is not None  # the loader fills it in
        return cls(
            agent=agent, method=method or s.scenario.method, seed=s.scenario.seed,
            test_points=grid.points(), grid_shape=grid.shape, extent=grid.extent,
            alpha=gp.alpha, beta=gp.beta, noise=gp.noise,
            threshold=h.threshold, r_min=h.r_min, r_max=h.r_max, sensitivity=h.sensitivity,
            max_tries=h.max_tries, sharing=s.sharing.mode, R_c=s.sharing.R_c,
            kappa=h.kappa, sentinel=h.sentinel, learn=gp.learn, refit_every=gp.refit_every,
            restarts=gp.restarts, alpha_bounds=gp.alpha_bounds,
            beta_bounds=gp.beta_bounds, noise_bounds=gp.noise_bounds,
            forbidden=None if touched is None else nofly.forbidden_cells(touched),
            scored=None if outside is None else ~outside.ravel(), core=core,
        )

    @property
    def lo(self) -> np.ndarray:
        return np.array([self.extent[0], self.extent[2]])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.extent[1], self.extent[3]])


@dataclass
class AgentState:
    """What one agent knows: its GP, its remaining plan, and what it has done."""

    config: AgentConfig
    gp: IncrementalGP
    plan: np.ndarray  # remaining planned points, (m, 2); plan[0] is the next to visit
    position: np.ndarray
    step: int = 0
    executed: list[tuple[float, float]] = field(default_factory=list)
    own: list[Measurement] = field(default_factory=list)
    known: dict[tuple[int, int], Measurement] = field(default_factory=dict)
    binary_map: np.ndarray | None = None
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    relocations: int = 0
    relocation_failures: int = 0
    peers_met: int = 0
    seen_messages: set[tuple[int, int]] = field(default_factory=set)
    # `safe` only: via-points of the leg to plan[0] (not measurement points), the unsafe
    # set U on the test grid, and how many steps reordered the plan or routed a leg.
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    unsafe: np.ndarray | None = None
    order_changes: int = 0
    detours: int = 0
    intent: np.ndarray | None = None  # where each plan point was meant to be, before moves
    deferred: int = 0  # the last `deferred` points of the plan were put off
    deferred_once: set[tuple[float, float]] = field(default_factory=set)
    prior_grid: np.ndarray | None = None  # `average` mode: the kept fused mean (the GP prior)
    prior_version: int = 0
    hypers: list = field(default_factory=list)  # `ml2`: each refit (planner.core.learn.Refit)
    # A method that senses on the way (`sense`): the GP of the measurements and the
    # sentinel readings, which judges the unsafe set, and those readings (x, y, value).
    safety: IncrementalGP | None = None
    sentinels: list[tuple[float, float, float]] = field(default_factory=list)
    # `safe-probe`: where it measured (or is going to measure) a region its sentinels
    # found, and whether plan[0] is such a probe now.
    probes: list[tuple[float, float]] = field(default_factory=list)
    probing: bool = False
    vias: dict[bytes, np.ndarray] = field(default_factory=dict)  # nofly.leg_vias' cache
    hough: dict = field(default_factory=dict)  # hotspots.detect_circles' memo

    @property
    def mean(self) -> np.ndarray:
        """The agent's estimate M over the test grid."""
        return self.gp.mean

    @property
    def var(self) -> np.ndarray:
        """The diagonal of the agent's posterior covariance S over the test grid."""
        return self.gp.var


def snapshot(state: AgentState) -> dict[str, object]:
    """What a restarted agent cannot recompute from its measurements and its plan: the
    counters and the method's bookkeeping, as plain JSON-able values (see `resume`)."""
    return {
        "relocations": state.relocations, "relocation_failures": state.relocation_failures,
        "peers_met": state.peers_met, "order_changes": state.order_changes,
        "detours": state.detours, "deferred": state.deferred,
        "deferred_once": sorted(state.deferred_once), "seen_messages": sorted(state.seen_messages),
        "intent": None if state.intent is None else state.intent.tolist(),
        "route": state.route.tolist(),
        "probes": [list(p) for p in state.probes], "probing": state.probing,
    }


def resume(state: AgentState, snap: dict) -> None:
    """Put back what `snapshot` kept, onto a state rebuilt from the measurements."""
    for key in ("relocations", "relocation_failures", "peers_met", "order_changes", "detours",
                "deferred"):
        setattr(state, key, int(snap[key]))
    state.deferred_once = {(float(x), float(y)) for x, y in snap["deferred_once"]}
    state.seen_messages = {(int(a), int(b)) for a, b in snap["seen_messages"]}
    state.route = np.array(snap["route"], dtype=float).reshape(-1, 2)
    # (a snapshot stored before probes were kept has none)
    state.probes = [(float(x), float(y)) for x, y in snap.get("probes", [])]
    state.probing = bool(snap.get("probing", False))
    if snap["intent"] is not None:
        intent = np.array(snap["intent"], dtype=float).reshape(-1, 2)
        # The intended points go with the plan they were saved beside.
        state.intent = intent if len(intent) == len(state.plan) else state.plan.copy()


def new_agent(config: AgentConfig, plan: np.ndarray, home: np.ndarray) -> AgentState:
    gp = IncrementalGP(config.test_points, config.alpha, config.beta, config.noise)
    state = AgentState(config=config, gp=gp, plan=np.array(plan, dtype=float),
                       position=np.array(home, dtype=float))
    if method_of(config.method).senses:
        state.safety = IncrementalGP(config.test_points, config.alpha, config.beta,
                                     config.noise)
    method_of(config.method).prepare(state)
    nofly.keep_out(state)
    return state


@dataclass(frozen=True)
class StepResult:
    """What a step changed, for the driver to act on and log."""

    step: int
    measurement: Measurement
    plan_changed: bool
    moved: int
    failed: int
    peers: tuple[int, ...]
    outbox: PeerMessage
    reordered: bool = False  # `safe`: the visiting order of the plan changed
    route: int = 0  # `safe`: via-points in state.route before plan[0]


def condition(state: AgentState, m: Measurement) -> bool:
    """Condition the GP on `m` unless it already has it (by origin and seq)."""
    # A non-finite reading or position (a faulty sensor, a corrupt peer message) would
    # poison the factorisation: it is kept out of the GP whatever its source.
    if m.key in state.known or not np.all(np.isfinite([m.x, m.y, m.value])):
        return False
    state.known[m.key] = m
    state.gp.add(np.array([m.x, m.y]), m.value)
    if state.safety is not None:
        state.safety.add(np.array([m.x, m.y]), m.value)
    return True


def _apply_peer(state: AgentState, msg: PeerMessage) -> bool:
    cfg = state.config
    if msg.sender == cfg.agent or (msg.sender, msg.step) in state.seen_messages:
        return False
    if not in_range(state.position, msg.position, cfg.R_c):
        return False
    state.seen_messages.add((msg.sender, msg.step))
    if cfg.sharing == "data":
        for m in msg.measurements:
            condition(state, m)
    elif cfg.sharing == "average" and msg.mean is not None and msg.var is not None:
        fused_mean, _ = average(state.mean, state.var, msg.mean, msg.var)
        set_prior(state, fused_mean)
    return True


def set_prior(state: AgentState, grid: np.ndarray) -> None:
    """Make `grid` (values on the test grid) the GP's prior mean, bilinear between cells."""
    cfg = state.config
    state.prior_grid = np.asarray(grid, dtype=float).copy()
    state.prior_version += 1
    prior = grid_interpolator(state.prior_grid, cfg.grid_shape, cfg.extent)
    state.gp.set_prior_mean(prior)
    if state.safety is not None:
        state.safety.set_prior_mean(prior)


def outbox(state: AgentState) -> PeerMessage:
    """The message this agent publishes for its neighbours, by sharing mode."""
    cfg = state.config
    pos = (float(state.position[0]), float(state.position[1]))
    if cfg.sharing == "data":
        return PeerMessage(cfg.agent, state.step, pos, tuple(state.known.values()))
    if cfg.sharing == "average":
        return PeerMessage(cfg.agent, state.step, pos, mean=state.mean.copy(),
                           var=state.var.copy())
    return PeerMessage(cfg.agent, state.step, pos)


def update_map(state: AgentState) -> None:
    """Eqs. 8 and 9 on the current estimate; circles are reused while the map is unchanged."""
    cfg = state.config
    new_map = hotspots.high_intensity_map(state.mean, cfg.grid_shape, cfg.threshold)
    if cfg.scored is not None:  # no hot region is mapped where no vehicle may go
        new_map &= cfg.scored.reshape(cfg.grid_shape)
    if not method_of(cfg.method).circles:
        state.binary_map = new_map
        return
    if state.binary_map is None or not np.array_equal(new_map, state.binary_map):
        state.circles = hotspots.detect_circles(
            new_map, cfg.extent, cfg.r_min, cfg.r_max, cfg.sensitivity, memo=state.hough
        )
    state.binary_map = new_map


def _replan(state: AgentState) -> tuple[int, int, bool, int]:
    """The method's part, then the area's hard limits whatever the method; counts the
    moves. Returns (points moved, points it could not move, reordered, via-points)."""
    r = method_of(state.config.method).replan(state)
    kept_out, vias = nofly.keep_out(state)
    moved = r.moved + kept_out
    state.relocations += moved
    state.relocation_failures += r.failed
    return moved, r.failed, r.reordered, r.route + vias


def step(
    state: AgentState, point: np.ndarray, value: float, inbox: Sequence[PeerMessage] = ()
) -> StepResult:
    """Algorithm 1's loop body for one agent: the agent has reached the head of its plan
    and read `value` at `point` (where it actually is)."""
    cfg = state.config
    point = np.asarray(point, dtype=float)
    m = Measurement(cfg.agent, state.step, float(point[0]), float(point[1]), float(value))
    state.own.append(m)
    state.executed.append((m.x, m.y))
    state.position = point
    state.plan = state.plan[1:]
    state.probing = False
    if state.intent is not None:
        state.intent = state.intent[1:]
    condition(state, m)

    peers = tuple(sorted({msg.sender for msg in inbox if _apply_peer(state, msg)}))
    state.peers_met += len(peers)
    if cfg.learn == "ml2":
        from planner.core.learn import maybe_refit  # scipy.optimize: loaded only when learning

        maybe_refit(state)
    update_map(state)

    moved, failed, reordered, route = _replan(state)
    state.step += 1
    changed = moved > 0 or reordered or route > 0
    return StepResult(state.step - 1, m, changed, moved, failed, peers, outbox(state),
                      reordered, route)


# Sentinel readings that may change one leg (the way to one planned point); past them
# the leg is flown as planned, so that no hot region can turn a vehicle for ever.
MAX_TURNS = 20


def sense(state: AgentState, point: np.ndarray, value: float) -> bool:
    """A reading the sensor streamed on the way to plan[0], at `point`: not a measurement.

    With a method that senses (`safe-sense`), a reading above `sentinel` x threshold says
    that a hot region lies close ahead, before the vehicle reaches it. It joins the
    safety model alone (the estimate, and so RMSE, stays the measurements'; with
    `safe-probe` it joins the estimate too, as a noisy reading), and the plan
    is placed again from `point`, where the vehicle now is, as after a step. Returns
    whether the plan or the leg's route changed: a driver then flies the new leg."""
    cfg = state.config
    # Most readings on the way are below the sentinel: that test comes first (a NaN
    # fails it too), as the simulator asks at every sample of a leg.
    if state.safety is None or not value > cfg.sentinel * cfg.threshold or not len(state.plan):
        return False
    point = np.asarray(point, dtype=float).reshape(2)
    if not (np.all(np.isfinite(point)) and np.isfinite(value)):
        return False
    add_sentinel(state, point, float(value))
    method = method_of(cfg.method)
    if state.probing:
        return False  # on its way into a region to measure it once
    if method.probes and _probe(state, point):
        return True
    state.position = point
    plan, route = state.plan.copy(), state.route.copy()
    _replan(state)
    return not (np.array_equal(plan, state.plan) and np.array_equal(route, state.route))


def add_sentinel(state: AgentState, point: np.ndarray, value: float) -> None:
    """What a sentinel reading teaches, without acting on it: it joins the safety model,
    the agent's list of sentinels and, with a method whose `stream_noise` is above 0,
    the estimate too. `sense` calls it, and so does a restarted planner replaying the
    sentinels it stored (`planner.flight.restore`)."""
    assert state.safety is not None
    state.safety.add(point, value)
    state.sentinels.append((float(point[0]), float(point[1]), value))
    method = method_of(state.config.method)
    if method.stream_noise > 0:
        state.gp.add(point, value, extra_noise=method.stream_noise * state.gp.alpha**2)


def _probe(state: AgentState, point: np.ndarray) -> bool:
    """`safe-probe`: the first sentinel of a region nobody has measured inside sends the
    vehicle on, `r_min` (the smallest region the circles model) past it along its
    heading, to measure the region once; that point replaces the plan's point nearest to
    it, so the number of measurements stays the plan's. Whether it did."""
    cfg = state.config
    known = [*state.probes, *((m.x, m.y) for m in state.known.values()
                              if m.value > cfg.threshold)]
    if known and np.min(np.hypot(*(np.array(known) - point).T)) < cfg.r_max:
        return False
    ahead = (state.route[0] if len(state.route) else state.plan[0]) - point
    norm = float(np.hypot(*ahead))
    if norm == 0:
        return False
    target = np.clip(point + ahead * (cfg.r_min / norm), cfg.lo, cfg.hi)
    if cfg.forbidden is not None:
        from planner.core import routing  # scipy: loaded only for a survey area

        if routing.leg_crosses(cfg.forbidden, cfg.extent, point, target):
            return False  # a survey area's no-fly cells stay out of reach, probe or not
    j = int(np.argmin(np.hypot(*(state.plan - target).T)))
    if j >= len(state.plan) - state.deferred:
        state.deferred -= 1
    keep = np.arange(len(state.plan)) != j
    state.plan = np.vstack([target, state.plan[keep]])
    if state.intent is not None:
        state.intent = np.vstack([target, state.intent[keep]])
    state.route = np.zeros((0, 2))
    state.position = point
    state.probing = True
    state.probes.append((float(target[0]), float(target[1])))
    return True


def mission(state: AgentState, limit: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What a driver uploads: the route's via-points then the plan, with the via-points
    that keep each later leg off a survey area's forbidden cells (`nofly.leg_vias`)
    before the point they lead to, and a parallel mask that is True for measurement
    points (the plan) and False for via-points. With `limit`, at least that many items
    and as few legs routed as that needs (a driver uploading a window of the plan)."""
    parts = [state.route.reshape(-1, 2)]
    flags = [np.zeros(len(parts[0]), dtype=bool)]
    plan = state.plan.reshape(-1, 2)
    count = len(parts[0])
    for k, p in enumerate(plan):
        if limit is not None and count >= limit:
            break
        count += 1
        if k:
            vias = nofly.leg_vias(state, plan[k - 1], p)
            parts.append(vias)
            flags.append(np.zeros(len(vias), dtype=bool))
            count += len(vias)
        parts.append(p[None, :])
        flags.append(np.ones(1, dtype=bool))
    return np.vstack(parts), np.concatenate(flags)

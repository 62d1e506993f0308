"""Generated swarms: a scenario for N followers from a formation shape, a topology family and
the number of followers that hear the leader (pure: the base scenario and any offsets are
passed in; bridge/scenario/writer.py writes the result as TOML, `formation scenario new`).

Shapes (offsets d_i0 from the leader, ENU, in the leader's horizontal plane; ``spacing_m`` is
the distance between neighbouring slots):
- circle: on a circle of radius max(10 m, N spacing / 2 pi) around the leader;
- grid: ceil(sqrt N) columns, rows as needed, centred on the leader;
- line: abreast along x through the leader;
- wedge: a V with the leader at its apex, arms 45 degrees either side of -y;
- or any offsets (an (N, 3) array: ``--offsets FILE.csv``).
A slot that would sit on the leader moves the whole shape by spacing / 2 along x.

Topologies (agents/graph.py): ``knn:K`` (each linked both ways to its K nearest slots),
``ring`` (in label order, which follows the shape), ``tree`` (the slots' minimum spanning tree),
``random`` (a seeded random spanning tree plus N // 2 links), ``complete``. The followers that
hear the leader are spread over the graph (``spread_leader_links``). The observer's exchange is
chosen for the graph (``agents.observer.choose_exchange``) unless given.

Initial states come from ``numpy.random.default_rng(seed)``: each follower within
``start_spread_m`` (per axis) of its slot, velocity within 0.5 m/s of zero per axis, a random
yaw, and an observer estimate within 0.3 m of the leader's initial position (velocity estimate
zero, as the paper's followers 2-3).

The ground: a plane ``GROUND_MARGIN_M`` below the lowest start (``ground_z_m``, ENU z), so every
vehicle starts above it and LAND ends on it (sim/land_detector.py). The leader's trajectory and
the shapes stay in the start's horizontal plane or climb, so the formation never reaches it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from agents.graph import (
    GraphError,
    complete_links,
    hop_distances,
    knn_links,
    random_links,
    ring_links,
    spread_leader_links,
    swarm_graph,
    tree_links,
)
from agents.observer import choose_exchange, one_sweep_loop_radius
from sim.scenario import FollowerSpec, Scenario, ScenarioError
from sim.vehicle import VehicleState

SHAPES = ("circle", "grid", "line", "wedge")
TOPOLOGY_FAMILIES = ("knn:K", "ring", "tree", "random", "complete")
GROUND_MARGIN_M = 5.0  # the generated ground plane lies this far below the lowest start (m)
MAX_FOLLOWERS = 999  # labels 0..999: what the port plan serves (bridge/swarm/ports.py MAX_LABEL)


def default_leader_links(n_followers: int) -> int:
    """How many followers hear the leader unless told: one in five, at least one (3 of 16,
    10 of 50). Fewer slow the collective mode on sparse graphs: 50 followers on knn:2 (a ring)
    form in 12.6 s with 5 hearing the leader, in 6.2 s with 10 (benchmarks/bench_generated.py)."""
    return max(1, round(n_followers / 5))


def shape_offsets(shape: str, n_followers: int, spacing_m: float = 2.0) -> np.ndarray:
    """Offsets d_i0 (N, 3) in m of the shape's N slots, in label order."""
    n, s = n_followers, float(spacing_m)
    if n < 1:
        raise ScenarioError(f"followers must be at least 1, got {n}")
    if not (math.isfinite(s) and s > 0):
        raise ScenarioError(f"spacing must be positive, got {spacing_m}")
    i = np.arange(n, dtype=float)
    if shape == "circle":
        radius = max(10.0, n * s / (2 * math.pi))
        ang = 2 * math.pi * i / n
        off = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)])
    elif shape == "grid":
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        r, c = np.divmod(i, cols)
        off = np.column_stack([(c - (cols - 1) / 2) * s, ((rows - 1) / 2 - r) * s, np.zeros(n)])
    elif shape == "line":
        off = np.column_stack([(i - (n - 1) / 2) * s, np.zeros(n), np.zeros(n)])
    elif shape == "wedge":
        rank = np.floor(i / 2) + 1
        arm = np.where(i % 2 == 0, 1.0, -1.0)
        h = math.sqrt(0.5)
        off = np.column_stack([arm * rank * s * h, -rank * s * h, np.zeros(n)])
    else:
        raise ScenarioError(f"shape must be one of {', '.join(SHAPES)}, got {shape!r}")
    if (np.linalg.norm(off, axis=1) < s / 4).any():  # a slot on the leader
        off[:, 0] += s / 2
    return off


def check_offsets(offsets_m) -> np.ndarray:
    """Offsets as an (N, 3) float array; raises ScenarioError naming the row at fault (rows
    counted from 1: the follower's label)."""
    off = np.asarray(offsets_m, dtype=float)
    if off.ndim != 2 or off.shape[1] != 3 or len(off) < 1:
        raise ScenarioError(f"offsets must be N rows of x, y, z (m), got shape {off.shape}")
    for k, row in enumerate(off, start=1):
        if not np.isfinite(row).all():
            raise ScenarioError(f"offsets row {k} (follower {k}) is not finite: {row.tolist()}")
    if len(off) > MAX_FOLLOWERS:
        raise ScenarioError(f"at most {MAX_FOLLOWERS} followers, got {len(off)}")
    for k in range(len(off)):
        d = np.linalg.norm(off[k + 1:] - off[k], axis=1)
        if (d < 1e-6).any():
            j = k + 2 + int(np.argmax(d < 1e-6))
            raise ScenarioError(f"offsets rows {k + 1} and {j} are the same slot {off[k].tolist()}")
    return off


def parse_topology(text: str) -> tuple[str, int]:
    """"knn:K" -> ("knn", K); "ring" -> ("ring", 0); ScenarioError naming the bad value."""
    name, sep, arg = text.partition(":")
    if name == "knn":
        if not sep or not arg.isdigit() or int(arg) < 1:
            raise ScenarioError(f"topology knn needs a positive K (knn:K, e.g. knn:2), got {text!r}")
        return "knn", int(arg)
    if name in ("ring", "tree", "random", "complete") and not sep:
        return name, 0
    raise ScenarioError(f"topology must be one of {', '.join(TOPOLOGY_FAMILIES)}, got {text!r}")


def follower_links(topology: str, offsets_m: np.ndarray, rng: np.random.Generator) -> set[tuple[int, int]]:
    kind, k = parse_topology(topology)
    n = len(offsets_m)
    try:
        if kind == "knn":
            return knn_links(offsets_m, k)
        if kind == "ring":
            return ring_links(n)
        if kind == "tree":
            return tree_links(offsets_m)
        if kind == "random":
            return random_links(n, rng)
        return complete_links(n)
    except GraphError as exc:
        raise ScenarioError(f"topology {topology}: {exc}") from None


@dataclass(frozen=True)
class SwarmRequest:
    """What `formation scenario new` asks for (None: the default named in the module docstring)."""

    n_followers: int | None = None  # None: len(offsets_m)
    shape: str = "circle"
    topology: str = "knn:2"
    leader_links: int | None = None  # None: default_leader_links(N)
    seed: int = 0
    offsets_m: np.ndarray | None = None  # overrides the shape
    spacing_m: float = 2.0
    start_spread_m: float = 2.0
    exchange: str | None = None  # None: chosen for the graph
    outer_rate_hz: float | None = None  # None: the base scenario's
    duration_s: float | None = None
    name: str | None = None


def generate(base: Scenario, req: SwarmRequest) -> tuple[Scenario, str]:
    """The generated scenario (the base's vehicles, leader, gains and timing; the realistic
    profile) and why its exchange was chosen. Raises ScenarioError naming what is wrong."""
    if req.offsets_m is not None:
        offsets = check_offsets(req.offsets_m)
        if req.n_followers is not None and req.n_followers != len(offsets):
            raise ScenarioError(f"followers: {req.n_followers} asked for, but the offsets have {len(offsets)} rows")
        shape = "offsets"
    else:
        if req.n_followers is None or not 1 <= req.n_followers <= MAX_FOLLOWERS:
            raise ScenarioError(f"followers must be in 1..{MAX_FOLLOWERS}, got {req.n_followers}")
        offsets = shape_offsets(req.shape, req.n_followers, req.spacing_m)
        shape = req.shape
    n = len(offsets)
    if not (math.isfinite(req.start_spread_m) and req.start_spread_m >= 0):
        raise ScenarioError(f"start spread must not be negative, got {req.start_spread_m}")
    rng = np.random.default_rng(req.seed)
    pairs = follower_links(req.topology, offsets, np.random.default_rng([req.seed, 1]))
    n_leader = default_leader_links(n) if req.leader_links is None else req.leader_links
    try:
        graph = swarm_graph(n, pairs, spread_leader_links(n, pairs, n_leader))
    except GraphError as exc:
        groups = len(set(tuple(hop_distances(n, pairs, [k])[1:] <= n) for k in range(1, n + 1)))
        hint = (f" (the followers' links form {groups} separate groups: raise K, or let at least {groups} "
                "followers hear the leader)" if groups > 1 else "")
        raise ScenarioError(f"topology {req.topology} with {n_leader} leader link(s): {exc}{hint}") from None
    s = base.with_overrides(outer_rate_hz=req.outer_rate_hz, duration_s=req.duration_s)
    p0, _, _ = s.trajectory.state(0.0)
    params = base.followers[0].params
    followers = []
    for k in range(1, n + 1):
        off = offsets[k - 1]
        start = p0 + off + rng.uniform(-req.start_spread_m, req.start_spread_m, 3)
        initial = VehicleState(start, rng.uniform(-0.5, 0.5, 3), np.array([0.0, rng.uniform(-math.pi, math.pi), 0.0]))
        followers.append(FollowerSpec(k, params, initial, off.copy(), p0 + rng.uniform(-0.3, 0.3, 3), np.zeros(3)))
    if req.exchange is None:
        kind, why = choose_exchange(graph)
    else:
        kind, why = req.exchange, "as asked"
    try:
        exchange = dataclasses.replace(s.exchange, kind=kind, jacobi_radius=graph.jacobi_radius())
    except ValueError as exc:
        raise ScenarioError(f"exchange: {exc}") from None
    topo = req.topology.replace(":", "")
    name = req.name or f"swarm{n}-{shape}-{topo}-l{n_leader}"
    desc = (f"generated: {n} followers, {shape}, topology {req.topology}, {n_leader} hearing the leader, "
            f"seed {req.seed}, {kind} exchange")
    out = dataclasses.replace(s, name=name, description=desc, swarm_id=name, followers=tuple(followers), graph=graph,
                              exchange=exchange, profile_name="realistic", ground_z_m=ground_below(followers, p0))
    return out, why


def ground_below(followers, leader_start_enu_m) -> float:
    """The ground plane's ENU z: GROUND_MARGIN_M below the lowest start (the followers' and the
    leader's), rounded down to a centimetre so the written file reads back the same."""
    lowest = min([float(f.initial.p_enu_m[2]) for f in followers] + [float(leader_start_enu_m[2])])
    return math.floor((lowest - GROUND_MARGIN_M) * 100.0) / 100.0


def graph_figures(s: Scenario) -> dict:
    """The figures `formation scenario new` prints for a scenario's graph: degrees (the leader's
    link counted), the followers that hear the leader, the Jacobi radius (the pipelined
    exchange's constant), the one-sweep exchange's loop radius (``one_sweep_loop_radius``), the
    algebraic connectivity (lambda_2 of the followers' Laplacian), lambda_min(H) (the leader's
    hold on the slowest collective mode), and the gain rule's scales of the follower links
    (``PositionGains.law_weights``: 1 where an agent's degree is within degree_cap)."""
    g = s.graph
    d = g.degrees()
    scales = []
    for i in range(1, g.n_followers + 1):
        nb = g.neighbours(i)
        labels = sorted(nb)
        w = np.array([nb[j] for j in labels])
        lw = s.position.law_weights(w, labels.index(0) if 0 in nb else -1)
        scales.append(min((lw[k] / w[k] for k, j in enumerate(labels) if j != 0), default=1.0))
    return {"followers": g.n_followers, "links": sum(1 for j, _ in g.edges if j != 0) // 2,
            "degree_min": int(d.min()), "degree_mean": float(d.mean()), "degree_max": int(d.max()),
            "leader_hearers": list(g.leader_hearers()), "jacobi_radius": g.jacobi_radius(),
            "one_sweep_loop_radius": one_sweep_loop_radius(g),
            "algebraic_connectivity": g.algebraic_connectivity(), "leader_connectivity": g.leader_connectivity(),
            "exchange": s.exchange.kind, "degree_cap": s.position.degree_cap,
            "gain_scaled_followers": sum(1 for c in scales if c < 1.0), "gain_scale_min": float(min(scales))}

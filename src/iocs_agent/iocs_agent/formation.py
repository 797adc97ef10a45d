"""Formation goals and interaction graphs, and when a formation counts as reached.

Agent 0 is the leader. An edge ``(i, j)`` means agent i observes agent j (``a_ij = 1``). Positions
are in metres in the world frame, which is the common frame.

The graph generators (:data:`GRAPHS`, :func:`named_graph`) give graphs that keep the law's
assumptions (see :func:`placement_order`): a leader that observes nobody, a first follower that
observes only the leader, and every other agent observing at least two agents placed before it
(a DAG rooted at the leader: no follower cycles, method.md F11). The longest chain of observations
to the leader (:func:`graph_depth`) is what limits convergence as N grows (docs/formations.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Edges = tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Phase:
    """From tick ``start_tick`` on, agent i drives to ``desired[i]`` (N, 2) [m]."""

    start_tick: int
    desired: FloatArray


@dataclass(frozen=True)
class Formation:
    """The graph and the goal phases of a run.

    Raises:
        ValueError: on an edge naming an unknown agent, a self-loop, a leader that observes
            another agent, a follower that cannot reach the leader (no spanning tree rooted at
            agent 0), a phase of the wrong size, non-finite positions or unsorted phases.
    """

    num_agents: int
    edges: tuple[tuple[int, int], ...]
    phases: tuple[Phase, ...]
    desired_heading: float = 0.0

    def __post_init__(self) -> None:
        n = self.num_agents
        if not isinstance(n, int) or n < 1:
            raise ValueError(f'num_agents must be a positive integer, got {n!r}')
        edges = tuple((int(i), int(j)) for i, j in self.edges)
        object.__setattr__(self, 'edges', edges)
        for i, j in edges:
            if not (0 <= i < n and 0 <= j < n):
                raise ValueError(f'edge ({i}, {j}) names an agent outside 0..{n - 1}')
            if i == j:
                raise ValueError(f'edge ({i}, {j}) is a self-loop')
            if i == 0:
                raise ValueError(f'the leader (agent 0) must observe no agent, but edge ({i}, {j}) says it does')
        if len(set(edges)) != len(edges):
            raise ValueError('the graph lists an edge twice')
        unreachable = sorted(set(range(n)) - _reaching_leader(n, edges))
        if unreachable:
            raise ValueError(
                f'no spanning tree rooted at the leader: agents {unreachable} have no chain of observed '
                'agents that ends at agent 0'
            )
        if not self.phases:
            raise ValueError('a formation needs at least one phase')
        last = -1
        for k, phase in enumerate(self.phases):
            desired = np.asarray(phase.desired, dtype=float)
            if desired.shape != (n, 2):
                raise ValueError(f'phase {k}: desired must hold {n} positions (x, y), got shape {desired.shape}')
            if not np.all(np.isfinite(desired)):
                raise ValueError(f'phase {k}: desired positions must be finite')
            if phase.start_tick <= last or (k == 0 and phase.start_tick != 0):
                raise ValueError('phases must start at tick 0 and be sorted by strictly increasing start_tick')
            last = phase.start_tick
        if not np.isfinite(self.desired_heading):
            raise ValueError('desired_heading must be finite')

    def neighbours(self, agent: int) -> list[int]:
        """The agents that ``agent`` observes, in edge order."""
        return [j for i, j in self.edges if i == agent]

    def neighbour_table(self) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Neighbour indices (N, K) padded with 0 and their mask (N, K), ``K = max(1, max degree)``."""
        lists = [self.neighbours(i) for i in range(self.num_agents)]
        width = max(1, max(len(x) for x in lists))
        index = np.zeros((self.num_agents, width), dtype=np.intp)
        mask = np.zeros((self.num_agents, width), dtype=bool)
        for i, row in enumerate(lists):
            index[i, : len(row)] = row
            mask[i, : len(row)] = True
        return index, mask

    def phase_at(self, tick: int) -> int:
        """Index of the phase in force at ``tick``."""
        index = 0
        for k, phase in enumerate(self.phases):
            if tick >= phase.start_tick:
                index = k
        return index

    def desired_at(self, tick: int) -> FloatArray:
        """Desired positions (N, 2) [m] in force at ``tick``."""
        return np.asarray(self.phases[self.phase_at(tick)].desired, dtype=float)


def _reaching_leader(n: int, edges: Sequence[tuple[int, int]]) -> set[int]:
    """Agents with a chain of observed agents to the leader (the leader included)."""
    reached = {0}
    grew = True
    while grew:
        grew = False
        for i, j in edges:
            if j in reached and i not in reached:
                reached.add(i)
                grew = True
    return reached


def two_predecessor_graph(num_agents: int) -> Edges:
    """The DAG of method.md section 5: agent 1 observes 0; agent i >= 2 observes i-1 and i-2.

    The paper's chain: its depth is N - 1, which is why it stops converging as N grows.
    """
    edges: list[tuple[int, int]] = []
    for i in range(1, num_agents):
        edges.append((i, i - 1))
        if i >= 2:
            edges.append((i, i - 2))
    return tuple(edges)


def star_graph(num_agents: int) -> Edges:
    """Agent 1 observes 0; every agent i >= 2 observes 0 and 1 (depth 2, fan-out N - 1)."""
    edges: list[tuple[int, int]] = [(1, 0)] if num_agents > 1 else []
    for i in range(2, num_agents):
        edges += [(i, 0), (i, 1)]
    return tuple(edges)


def binary_tree_graph(num_agents: int) -> Edges:
    """method.md section 9's binary-tree-like graph: agent i >= 2 observes its parent p = (i-1)//2
    and the agent before it, p - 1 (agent 2 observes 0 and 1); agent 1 observes 0.

    Agents are placed in index order; depth about log2 N, fan-in 2, fan-out at most 4.
    """
    edges: list[tuple[int, int]] = [(1, 0)] if num_agents > 1 else []
    for i in range(2, num_agents):
        parent = (i - 1) // 2
        edges += [(i, parent), (i, parent - 1 if parent >= 1 else 1)]
    return tuple(edges)


def placement_by_distance(desired: ArrayLike) -> tuple[int, ...]:
    """Agents sorted by the distance of their desired position from the leader's (leader first).

    Distances equal up to 1e-7 of the formation's extent count as ties and keep the index order
    (so that rounding, e.g. of a scenario file, does not reorder symmetric agents). This is the
    order in which the geometric generators place agents.
    """
    points = _points(desired)
    distance = np.linalg.norm(points[1:] - points[0], axis=1)
    return (0, *(1 + m for m in _nearest_first(distance, _tolerance(points))))


def nearest_predecessors_graph(desired: ArrayLike, k: int = 2) -> Edges:
    """Each agent observes the ``k`` already-placed agents nearest to its desired position.

    Agents are placed by distance from the leader (:func:`placement_by_distance`); the first
    follower observes only the leader. Observed agents are as near as the law allows (what a
    range-limited sensor needs), but the depth grows with the formation's extent in spacings
    (about N / 2 on a circle or a line, about sqrt(N) on a grid with the leader in the middle).

    Args:
        desired: (N, 2) desired positions (any length unit); agent 0 is the leader.
        k: agents observed by every agent from the third placed on (>= 2).
    """
    if k < 2:
        raise ValueError(f'k must be at least 2 (the law needs two observed agents), got {k}')
    points = _points(desired)
    order = placement_by_distance(points)
    tolerance = _tolerance(points)
    edges: list[tuple[int, int]] = []
    for rank, agent in enumerate(order[1:], start=1):
        placed = np.array(order[:rank])
        distance = np.linalg.norm(points[placed] - points[agent], axis=1)
        edges += [(agent, int(placed[m])) for m in _nearest_first(distance, tolerance)[:k]]
    return _checked(len(points), edges)


def layered_tree_graph(num_agents: int, desired: ArrayLike | None = None) -> Edges:
    """A layered tree of depth ceil(log2 N): every agent observes two agents of the layer before it.

    Layer 0 is the leader, layer 1 the first follower, layer L >= 2 holds the next 2**(L-1) agents
    (the agents of layer 2 observe agent 1 and the leader). Without ``desired``, agents are placed
    in index order and agent q of layer L observes agents q//2 and q//2 + 1 (cyclically) of layer
    L - 1 (fan-out at most 4). With ``desired`` (N, 2), agents are placed by distance from the
    leader (:func:`placement_by_distance`) and each observes the two agents of the layer before it
    nearest to its desired position (shorter edges, fan-out not bounded).
    """
    if desired is None:
        order: tuple[int, ...] = tuple(range(num_agents))
        points = None
    else:
        points = _points(desired)
        if len(points) != num_agents:
            raise ValueError(f'desired holds {len(points)} positions, expected {num_agents}')
        order = placement_by_distance(points)
        tolerance = _tolerance(points)
    layers: list[list[int]] = [list(order[:1]), list(order[1:2])]
    start = 2
    while start < num_agents:
        size = 2 ** (len(layers) - 1)
        layers.append(list(order[start:start + size]))
        start += size
    edges: list[tuple[int, int]] = [(order[1], order[0])] if num_agents > 1 else []
    for depth in range(2, len(layers)):
        previous = layers[depth - 1] if len(layers[depth - 1]) >= 2 else layers[depth - 1] + layers[depth - 2]
        for q, agent in enumerate(layers[depth]):
            if points is None:
                first = q // 2 % len(previous)
                observed = [previous[first], previous[(first + 1) % len(previous)]]
            else:
                distance = np.linalg.norm(points[previous] - points[agent], axis=1)
                observed = [previous[m] for m in _nearest_first(distance, tolerance)[:2]]
            edges += [(agent, j) for j in observed]
    return _checked(num_agents, edges)


#: Graph generators by name: each takes the desired positions (N, 2) of the first phase (any length
#: unit, agent 0 the leader) and returns edges that satisfy :func:`placement_order`.
GRAPHS: dict[str, Callable[[FloatArray], Edges]] = {
    'two_predecessor': lambda desired: two_predecessor_graph(len(desired)),
    'star': lambda desired: star_graph(len(desired)),
    'binary_tree': lambda desired: binary_tree_graph(len(desired)),
    'layered_tree': lambda desired: layered_tree_graph(len(desired), desired),
    'nearest_predecessors': lambda desired: nearest_predecessors_graph(desired),
}


def named_graph(name: str, desired: ArrayLike) -> Edges:
    """The edges of the generator ``name`` (a key of :data:`GRAPHS`) for desired positions (N, 2).

    Raises:
        ValueError: an unknown name (the message lists the known ones), or bad positions.
    """
    if name not in GRAPHS:
        raise ValueError(f'unknown graph {name!r} (known: {", ".join(GRAPHS)})')
    points = _points(desired)
    return _checked(len(points), GRAPHS[name](points))


def placement_order(num_agents: int, edges: Sequence[tuple[int, int]]) -> tuple[int, ...]:
    """An order in which agents can be placed so that the law's assumptions hold, leader first.

    The assumptions (method.md 5, F11): the leader (agent 0) observes nobody; exactly one follower,
    the first placed, observes the leader and nobody else; every other agent observes at least two
    agents, all placed before it (no cycle). Such a graph is a DAG whose only agent without
    observations is the leader, so every agent has a chain of observations to it.

    Returns:
        The agents in a placement order: leader, first follower, then the others (lowest index first
        among those whose observed agents are all placed).

    Raises:
        ValueError: naming the agent or the cycle that breaks an assumption.
    """
    if num_agents < 1:
        raise ValueError(f'a graph needs at least one agent (the leader), got {num_agents}')
    observes: list[set[int]] = [set() for _ in range(num_agents)]
    for i, j in edges:
        if not (0 <= i < num_agents and 0 <= j < num_agents) or i == j:
            raise ValueError(f'edge ({i}, {j}) is a self-loop or names an agent outside 0..{num_agents - 1}')
        observes[i].add(j)
    if observes[0]:
        raise ValueError(f'the leader (agent 0) must observe nobody, but observes {sorted(observes[0])}')
    if num_agents == 1:
        return (0,)
    first = [i for i in range(1, num_agents) if observes[i] == {0}]
    if len(first) != 1:
        raise ValueError(f'exactly one follower must observe only the leader, found {first or "none"}')
    for i in range(1, num_agents):
        if i != first[0] and len(observes[i]) < 2:
            raise ValueError(f'agent {i} observes {sorted(observes[i])}: every follower but the first must '
                             'observe at least two agents')
    order = [0, first[0]]
    placed = set(order)
    while len(order) < num_agents:
        ready = [i for i in range(num_agents) if i not in placed and observes[i] <= placed]
        if not ready:
            rest = sorted(set(range(num_agents)) - placed)
            raise ValueError(f'agents {rest} observe each other in a cycle (follower cycles: method.md F11)')
        order.append(ready[0])
        placed.add(ready[0])
    return tuple(order)


def graph_depth(num_agents: int, edges: Sequence[tuple[int, int]]) -> int:
    """The longest chain of observations from any agent to the leader, in edges (0 for one agent).

    Raises ValueError if the graph breaks :func:`placement_order`'s assumptions.
    """
    depth = _depths(num_agents, edges, longest=True)
    return int(max(depth))


def mean_walk_depth(num_agents: int, edges: Sequence[tuple[int, int]]) -> float:
    """The largest, over agents, expected length of a walk to the leader that follows a uniformly
    chosen observed agent at every step.

    The estimator of eq. 13 averages what an agent's observed agents report, so an error made at one
    agent reaches the others weighted like this walk; the paper's chain has N/ 1.5 + O(1), a tree log2 N.
    """
    return float(max(_depths(num_agents, edges, longest=False)))


def fan_in(num_agents: int, edges: Sequence[tuple[int, int]]) -> int:
    """The largest number of agents that one agent observes (its degree, deg_i)."""
    counts = np.bincount([i for i, _ in edges], minlength=num_agents)
    return int(counts.max()) if len(counts) else 0


def fan_out(num_agents: int, edges: Sequence[tuple[int, int]]) -> int:
    """The largest number of agents that observe one agent."""
    counts = np.bincount([j for _, j in edges], minlength=num_agents)
    return int(counts.max()) if len(counts) else 0


def _depths(num_agents: int, edges: Sequence[tuple[int, int]], longest: bool) -> list[float]:
    """Per agent: the longest chain to the leader, or the expected length of a uniform walk to it."""
    order = placement_order(num_agents, edges)
    observes: list[list[int]] = [[] for _ in range(num_agents)]
    for i, j in edges:
        observes[i].append(j)
    depth = [0.0] * num_agents
    for agent in order[1:]:
        above = [depth[j] for j in observes[agent]]
        depth[agent] = 1.0 + (max(above) if longest else sum(above) / len(above))
    return depth


def _checked(num_agents: int, edges: Sequence[tuple[int, int]]) -> Edges:
    """The edges as a tuple, after :func:`placement_order` confirmed the law's assumptions."""
    out = tuple((int(i), int(j)) for i, j in edges)
    placement_order(num_agents, out)
    return out


def _nearest_first(distance: FloatArray, tolerance: float) -> list[int]:
    """Indices of ``distance`` from the smallest; values within ``tolerance`` of a group's first keep index order."""
    by_distance = sorted(range(len(distance)), key=lambda m: (distance[m], m))
    out: list[int] = []
    group: list[int] = []
    for m in by_distance:
        if group and distance[m] - distance[group[0]] > tolerance:
            out += sorted(group)
            group = []
        group.append(m)
    return out + sorted(group)


def _tolerance(points: FloatArray) -> float:
    """Distances closer than this count as equal: 1e-7 of the formation's extent."""
    return 1e-7 * float(np.ptp(points, axis=0).max()) if len(points) > 1 else 0.0


def _points(desired: ArrayLike) -> FloatArray:
    points = np.asarray(desired, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 1:
        raise ValueError(f'desired positions must be (N, 2) with N >= 1, got shape {points.shape}')
    if not np.all(np.isfinite(points)):
        raise ValueError('desired positions must be finite')
    return points


def in_box(points: ArrayLike, desired: ArrayLike, half_width: float) -> NDArray[np.bool_]:
    """Whether every agent is within ``half_width`` [m] of its desired position on both axes.

    Args:
        points: (..., N, 2) positions of the controlled points.
        desired: (N, 2) desired positions.

    Returns:
        (...) booleans.
    """
    error = np.abs(np.asarray(points, dtype=float) - np.asarray(desired, dtype=float))
    return np.all(error <= half_width, axis=(-1, -2))


def position_errors(points: ArrayLike, desired: ArrayLike) -> FloatArray:
    """Euclidean distance (..., N) [m] of each agent from its desired position."""
    return np.linalg.norm(np.asarray(points, dtype=float) - np.asarray(desired, dtype=float), axis=-1)

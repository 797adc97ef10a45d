"""Formation goals and interaction graphs, and when a formation counts as reached.

Agent 0 is the leader. An edge ``(i, j)`` means agent i observes agent j (``a_ij = 1``). Positions
are in metres in the world frame, which is the common frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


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


def two_predecessor_graph(num_agents: int) -> tuple[tuple[int, int], ...]:
    """The DAG of method.md section 5: agent 1 observes 0; agent i >= 2 observes i-1 and i-2."""
    edges: list[tuple[int, int]] = []
    for i in range(1, num_agents):
        edges.append((i, i - 1))
        if i >= 2:
            edges.append((i, i - 2))
    return tuple(edges)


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

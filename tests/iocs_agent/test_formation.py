import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iocs_agent.formation import (
    GRAPHS,
    Formation,
    Phase,
    binary_tree_graph,
    fan_in,
    fan_out,
    graph_depth,
    in_box,
    layered_tree_graph,
    mean_walk_depth,
    named_graph,
    nearest_predecessors_graph,
    placement_by_distance,
    placement_order,
    position_errors,
    star_graph,
    two_predecessor_graph,
)

SQUARE = np.array([[0.8, 0.9], [0.5, 0.6], [0.8, 0.3], [1.1, 0.6]])


def test_two_predecessor_graph():
    assert two_predecessor_graph(4) == ((1, 0), (2, 1), (2, 0), (3, 2), (3, 1))
    assert two_predecessor_graph(1) == ()


def test_neighbour_table_pads_and_masks():
    f = Formation(4, two_predecessor_graph(4), (Phase(0, SQUARE),))
    index, mask = f.neighbour_table()
    assert index.shape == (4, 2)
    assert mask.tolist() == [[False, False], [True, False], [True, True], [True, True]]
    assert index[3].tolist() == [2, 1]
    assert f.neighbours(2) == [1, 0]


@pytest.mark.parametrize(('edges', 'message'), [
    (((1, 0), (2, 5)), 'outside'),
    (((1, 0), (2, 2)), 'self-loop'),
    (((1, 0), (0, 1)), 'leader'),
    (((1, 0), (2, 3), (3, 2)), 'spanning tree'),
    (((1, 0), (1, 0)), 'twice'),
])
def test_bad_graphs_are_refused(edges, message):
    with pytest.raises(ValueError, match=message):
        Formation(4, edges, (Phase(0, SQUARE),))


def test_phases_are_checked():
    with pytest.raises(ValueError, match='4 positions'):
        Formation(4, two_predecessor_graph(4), (Phase(0, SQUARE[:3]),))
    with pytest.raises(ValueError, match='sorted'):
        Formation(4, two_predecessor_graph(4), (Phase(0, SQUARE), Phase(0, SQUARE)))
    with pytest.raises(ValueError, match='finite'):
        Formation(4, two_predecessor_graph(4), (Phase(0, SQUARE * np.nan),))


def test_desired_follows_the_phase_schedule():
    f = Formation(4, two_predecessor_graph(4), (Phase(0, SQUARE), Phase(300, SQUARE + 1)))
    assert f.phase_at(299) == 0 and f.phase_at(300) == 1
    assert f.desired_at(1000) == pytest.approx(SQUARE + 1)


def test_box_is_per_axis():
    desired = np.zeros((2, 2))
    assert in_box([[0.015, -0.015], [0.0, 0.0]], desired, 0.015)
    assert not in_box([[0.0151, 0.0], [0.0, 0.0]], desired, 0.015)
    # A diagonal offset inside the square box but outside its inscribed circle still counts.
    assert in_box([[0.014, 0.014], [0.0, 0.0]], desired, 0.015)
    assert position_errors([[3.0, 4.0]], [[0.0, 0.0]]) == pytest.approx([5.0])


# --- graph generators -----------------------------------------------------------------------------------

def law_assumptions_hold(n, edges):
    """Independent check: leader observes nobody, one first follower observing only the leader,
    every other follower observes >= 2 agents, no cycle (a DAG: depth-first search finds no back edge)."""
    observes = {i: {j for a, j in edges if a == i} for i in range(n)}
    assert all(0 <= j < n and j != i for i in observes for j in observes[i])
    assert not observes[0]
    if n == 1:
        return
    assert [i for i in range(1, n) if observes[i] == {0}].__len__() == 1
    assert all(len(observes[i]) >= 2 for i in range(1, n) if observes[i] != {0})
    state = dict.fromkeys(range(n), 0)  # 0 new, 1 on the stack, 2 done

    def visit(i):
        state[i] = 1
        for j in observes[i]:
            assert state[j] != 1, f'cycle through {i} -> {j}'
            if state[j] == 0:
                visit(j)
        state[i] = 2

    for i in range(n):
        if state[i] == 0:
            visit(i)


positions = st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=64)


@settings(max_examples=60, deadline=None)
@given(positions)
def test_every_generator_keeps_the_law_assumptions(points):
    desired = np.array(points)
    n = len(desired)
    for name in GRAPHS:
        edges = named_graph(name, desired)
        law_assumptions_hold(n, edges)
        order = placement_order(n, edges)
        assert sorted(order) == list(range(n)) and order[0] == 0
        rank = {agent: k for k, agent in enumerate(order)}
        assert all(rank[j] < rank[i] for i, j in edges)
        Formation(n, edges, (Phase(0, desired),))  # and the formation's own validation agrees


@settings(max_examples=30, deadline=None)
@given(positions)
def test_geometric_generators_observe_the_nearest_placed_agents(points):
    desired = np.array(points)
    tie = 1e-7 * float(np.ptp(desired, axis=0).max())  # distances this close count as equal (index order)
    order = placement_by_distance(desired)
    distance_to_leader = np.linalg.norm(desired[list(order)] - desired[0], axis=1)
    assert np.all(np.diff(distance_to_leader) >= -tie)
    edges = nearest_predecessors_graph(desired)
    for rank, agent in enumerate(order[1:], start=1):
        observed = [j for i, j in edges if i == agent]
        assert len(observed) == min(rank, 2)
        placed = [j for j in order[:rank] if j not in observed]
        if placed:
            farthest = max(np.linalg.norm(desired[observed] - desired[agent], axis=1))
            assert farthest <= min(np.linalg.norm(desired[placed] - desired[agent], axis=1)) + tie + 1e-12


def test_nearest_predecessors_on_a_line():
    desired = [[0, 0], [3, 0], [1, 0], [2, 0.1]]
    assert nearest_predecessors_graph(desired) == ((2, 0), (3, 2), (3, 0), (1, 3), (1, 2))
    assert nearest_predecessors_graph(desired, k=3)[-3:] == ((1, 3), (1, 2), (1, 0))
    with pytest.raises(ValueError, match='at least 2'):
        nearest_predecessors_graph(desired, k=1)


def test_small_graphs_by_hand():
    assert star_graph(4) == ((1, 0), (2, 0), (2, 1), (3, 0), (3, 1))
    assert binary_tree_graph(6) == ((1, 0), (2, 0), (2, 1), (3, 1), (3, 0), (4, 1), (4, 0), (5, 2), (5, 1))
    # layers [0], [1], [2, 3], [4, 5, 6, 7]: layer 3 observes two agents of layer 2 each
    assert layered_tree_graph(8) == ((1, 0), (2, 1), (2, 0), (3, 1), (3, 0),
                                     (4, 2), (4, 3), (5, 2), (5, 3), (6, 3), (6, 2), (7, 3), (7, 2))
    for generator in (star_graph, binary_tree_graph, layered_tree_graph, two_predecessor_graph):
        assert generator(1) == () and generator(2) == ((1, 0),)


def test_geometric_layered_tree_observes_the_nearest_of_the_layer_before():
    # leader at 0; by distance: 1 (layer 1), 2 and 3 (layer 2), then 4, 5 (layer 3)
    desired = [[0, 0], [1, 0], [-2, 0], [2, 0], [-3, 0], [3.5, 0]]
    assert layered_tree_graph(6, desired) == ((1, 0), (2, 0), (2, 1), (3, 1), (3, 0), (4, 2), (4, 3), (5, 3), (5, 2))
    with pytest.raises(ValueError, match='expected 5'):
        layered_tree_graph(5, desired)


@pytest.mark.parametrize('n', range(2, 65))
def test_depth_bounds(n):
    log_n = math.ceil(math.log2(n))
    assert graph_depth(n, two_predecessor_graph(n)) == n - 1
    assert graph_depth(n, star_graph(n)) == min(n - 1, 2)
    assert graph_depth(n, binary_tree_graph(n)) <= log_n
    assert graph_depth(n, layered_tree_graph(n)) == log_n
    ring = np.stack((np.cos(np.arange(n)), np.sin(np.arange(n))), axis=1)  # any positions
    assert graph_depth(n, layered_tree_graph(n, ring)) == log_n
    for generator in (star_graph, binary_tree_graph, layered_tree_graph):
        assert fan_in(n, generator(n)) == min(n - 1, 2)
    assert fan_out(n, layered_tree_graph(n)) <= 4
    assert fan_out(n, binary_tree_graph(n)) <= 5
    assert fan_out(n, star_graph(n)) == n - 1


def test_mean_walk_depth():
    # chain: h(i) = 1 + (h(i-1) + h(i-2)) / 2 -> 1, 1.5, 2.25
    assert mean_walk_depth(4, two_predecessor_graph(4)) == pytest.approx(2.25)
    assert mean_walk_depth(10, star_graph(10)) == pytest.approx(1.5)
    assert mean_walk_depth(1, ()) == 0.0 and graph_depth(1, ()) == 0


@pytest.mark.parametrize(('edges', 'message'), [
    (((1, 0), (0, 1)), 'leader'),
    (((1, 0), (2, 0), (3, 1), (3, 2)), 'exactly one follower'),
    (((1, 0), (2, 1), (3, 1), (3, 2)), 'agent 2 observes'),
    (((1, 0), (2, 0), (2, 3), (3, 1), (3, 2)), 'cycle'),
    (((1, 0), (2, 2)), 'self-loop'),
    (((1, 0), (2, 7)), 'outside'),
])
def test_placement_order_refuses_what_the_law_does_not_assume(edges, message):
    with pytest.raises(ValueError, match=message):
        placement_order(4, edges)


def test_placement_order_follows_the_observations():
    # agent 3 is the first follower, agent 1 needs 2 first
    edges = ((3, 0), (2, 3), (2, 0), (1, 2), (1, 3))
    assert placement_order(4, edges) == (0, 3, 2, 1)
    assert graph_depth(4, edges) == 3


def test_named_graph():
    desired = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert named_graph('two_predecessor', desired) == two_predecessor_graph(4)
    assert named_graph('nearest_predecessors', desired) == nearest_predecessors_graph(desired)
    with pytest.raises(ValueError, match='unknown graph .*known: two_predecessor, star'):
        named_graph('ring', desired)
    with pytest.raises(ValueError, match='finite'):
        named_graph('star', desired * np.nan)
    with pytest.raises(ValueError, match=r'\(N, 2\)'):
        named_graph('star', np.zeros((3, 3)))

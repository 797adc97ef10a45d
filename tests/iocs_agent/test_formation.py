import numpy as np
import pytest

from iocs_agent.formation import Formation, Phase, in_box, position_errors, two_predecessor_graph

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

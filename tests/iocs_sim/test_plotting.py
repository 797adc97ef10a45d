"""The project's matplotlib: Agg backend (no display), figures written and closed."""

from iocs_sim.plotting import pyplot, save_figure


def test_pyplot_is_on_agg_and_save_figure_writes_and_closes(tmp_path):
    plt = pyplot()
    assert plt.get_backend().lower() == 'agg'
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    name = save_figure(fig, tmp_path / 'line.png')
    assert name == 'line.png'
    assert (tmp_path / 'line.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert fig.number not in plt.get_fignums()

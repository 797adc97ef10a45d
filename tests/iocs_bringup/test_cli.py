"""The ``iocs`` command's own parsing (no run is started: every case here is refused before one)."""

import pytest

from iocs_bringup.cli import main, parse_agent_list, parse_remote_agents


def test_remote_agents_name_their_hosts_and_each_agent_once():
    assert parse_remote_agents(['pi-a:1,2', '3']) == {1: 'pi-a', 2: 'pi-a', 3: ''}
    assert parse_agent_list('0, 4') == (0, 4)
    with pytest.raises(ValueError, match='named twice'):
        parse_remote_agents(['pi-a:1', 'pi-b:1'])
    with pytest.raises(ValueError, match='comma-separated'):
        parse_agent_list('1,x')


@pytest.mark.parametrize('argv', [
    ['run', 'paper_static', '--discovery', 'multicast'],
    ['run', 'paper_static', '--discovery', '10.0.0.1'],  # an address needs its port
    ['host', '--agents', '1', '--domain-id', '7', '--discovery', 'server'],  # a host never starts a server
    ['host', '--agents', '1', '--domain-id', '7', '--discovery', 'auto'],
])
def test_one_discovery_flag_refuses_what_it_does_not_know(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert '--discovery' in err and 'ADDRESS:PORT of a discovery server' in err


def test_remote_agents_cannot_reach_a_loopback_discovery_server(capsys):
    code = main(['run', 'paper_static', '--discovery', 'server', '--remote-agents', 'pi-a:1', '--no-record'])
    assert code == 2
    assert 'give --interface IF' in capsys.readouterr().err


def test_a_negative_seed_is_refused_like_the_scenario_value(capsys):
    code = main(['run', 'paper_static', '--seed', '-3', '--no-record'])
    assert code == 2
    assert 'initial.seed' in capsys.readouterr().err

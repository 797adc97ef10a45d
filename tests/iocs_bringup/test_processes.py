"""Domain claims: a claimed or occupied domain is never handed out twice."""

import socket
import subprocess
import sys

import pytest

from iocs_bringup.processes import (
    Discovery,
    DomainError,
    claim_domain,
    domain_has_participants,
    participant_environment,
    participant_ports,
    reserve_domain,
    ros_environment,
    scoped_environment,
)


def free_domains(count):
    """Domains free right now (claimed and released: other test sessions may run beside this one)."""
    claims = [claim_domain() for _ in range(count)]
    for claim in claims:
        claim.release()
    return [c.domain_id for c in claims]


def test_a_claimed_domain_is_not_handed_out_again():
    a, b = free_domains(2)
    with claim_domain(candidates=[a, b]) as first:
        with claim_domain(candidates=[a, b]) as second:
            assert {first.domain_id, second.domain_id} == {a, b}
            with pytest.raises(DomainError, match='no free'):
                claim_domain(candidates=[a, b])
    with claim_domain(candidates=[a]) as again:  # released at the end of the block
        assert again.domain_id == a


def test_a_domain_claimed_by_another_process_is_refused_by_number():
    (d,) = free_domains(1)
    code = (f'import sys, time\nfrom iocs_bringup.processes import claim_domain\nc = claim_domain({d})\n'
            'print("claimed", flush=True)\nsys.stdin.read()')
    holder = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'claimed'
        with pytest.raises(DomainError, match=f'another iocs (run|process) on this machine \\(pid {holder.pid}\\)'):
            claim_domain(d)
        with pytest.raises(DomainError, match='no free'):
            claim_domain(candidates=[d])
    finally:
        holder.stdin.close()
        holder.wait(timeout=10)
    with claim_domain(d) as claim:
        assert claim.domain_id == d and not claim.had_participants


def test_a_domain_with_a_participant_port_taken_is_skipped():
    (d,) = free_domains(1)
    port = participant_ports(d)[3]  # as a fourth participant of the domain would hold it
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('0.0.0.0', port))
        with pytest.raises(DomainError, match='no free'):
            claim_domain(candidates=[d])
        with claim_domain(d) as asked:  # asked for by number: allowed, and reported
            assert asked.had_participants


def test_a_real_participant_is_seen(domain_id):
    assert not domain_has_participants(domain_id)
    code = ('import os, sys, rclpy\nrclpy.init()\nn = rclpy.create_node("holder")\nprint("up", flush=True)\n'
            'sys.stdin.read()\nn.destroy_node()\nrclpy.shutdown()')
    holder = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                              env=ros_environment(domain_id))
    try:
        assert holder.stdout.readline().strip() == 'up'
        assert domain_has_participants(domain_id)
    finally:
        holder.stdin.close()
        holder.wait(timeout=20)
    assert not domain_has_participants(domain_id)


def test_out_of_range_domains_are_refused():
    for bad in (-1, 233):
        with pytest.raises(DomainError, match='0..232'):
            claim_domain(bad)


def test_scoped_environment_restores_the_old_values(monkeypatch):
    monkeypatch.setenv('IOCS_TEST_A', 'before')
    monkeypatch.delenv('IOCS_TEST_B', raising=False)
    import os
    with scoped_environment({'IOCS_TEST_A': 'inside', 'IOCS_TEST_B': 'new'}):
        assert os.environ['IOCS_TEST_A'] == 'inside' and os.environ['IOCS_TEST_B'] == 'new'
    assert os.environ['IOCS_TEST_A'] == 'before' and 'IOCS_TEST_B' not in os.environ
    env = ros_environment(7, 'LOCALHOST')
    assert env['ROS_DOMAIN_ID'] == '7' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_the_ports_of_every_domain_are_real_ports():
    for d in (0, 1, 231, 232):
        ports = participant_ports(d)
        assert len(ports) >= 60 and ports[-1] <= 65535


def test_a_reserved_domain_takes_one_run_at_a_time():
    """A test reserves a domain for the runs it starts: each run may use it, but never two at once."""
    with reserve_domain() as reserved:
        d = reserved.domain_id
        with pytest.raises(DomainError, match='no free'):
            claim_domain(candidates=[d])  # not handed out to anyone else
        with claim_domain(d) as first:
            assert first.domain_id == d
            with pytest.raises(DomainError, match='another iocs run'):
                claim_domain(d)
        with claim_domain(d):  # the first run is over: the next may start
            pass
    code = ('import sys\nfrom iocs_bringup.processes import DomainError, claim_domain\n'
            'try:\n    claim_domain(int(sys.argv[1]))\nexcept DomainError as e:\n    print(e)\n    sys.exit(3)\n')
    with reserve_domain() as reserved, claim_domain(reserved.domain_id):
        child = subprocess.run([sys.executable, '-c', code, str(reserved.domain_id)], capture_output=True, text=True)
        assert child.returncode == 3 and 'another iocs run' in child.stdout  # a child's run while ours runs
    with reserve_domain() as reserved:
        child = subprocess.run([sys.executable, '-c', code, str(reserved.domain_id)], capture_output=True, text=True)
        assert child.returncode == 0, child.stdout  # a child may run on the domain its parent reserved


def test_a_run_environment_clears_inherited_fast_dds_settings_and_a_participant_takes_what_it_needs(tmp_path):
    inherited = {'PATH': '/usr/bin', 'ROS_DISCOVERY_SERVER': '10.0.0.1:11811', 'FASTDDS_BUILTIN_TRANSPORTS': 'SHM',
                 'FASTRTPS_DEFAULT_PROFILES_FILE': '/elsewhere.xml', 'FASTDDS_DEFAULT_PROFILES_FILE': '/elsewhere.xml'}
    env = Discovery(udp_only=True).environment(7, tmp_path, inherited)
    assert 'ROS_DISCOVERY_SERVER' not in env and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env
    assert env['FASTDDS_BUILTIN_TRANSPORTS'] == 'UDPv4'
    assert participant_environment(env) == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '7',
                                            'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}

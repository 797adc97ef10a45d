"""Several agents in one process: each its own node ``/agent_<i>/iocs_agent``, all on one executor.

    python -m iocs_agent.pack --agents 0,1,2 --ros-args --params-file FILE

Every agent is an :class:`iocs_agent.node.AgentNode` exactly as in its own process (same topics,
same parameters, found in the params file by its full name ``/agent_<i>/iocs_agent``, the same
commands); shared are the process, its DDS participant, its executor (:mod:`iocs_agent.spin`) and
what :class:`iocs_agent.node.PackedAgents` lists: a topic several of the agents observe is taken
once, the publisher check runs once a second for all, and the law's steps of a tick are taken in one
call per group of agents with as many neighbours. One process per agent costs a participant, a
Python interpreter (about 66 MB) and an executor each; LOCALHOST discovery matches at most 32
participants. Do not pass ``-r __ns:=...``: every agent has its own namespace.

Arguments (before ``--ros-args``):
    --agents LIST: comma-separated agent ids, or ranges ``A-B`` (inclusive), e.g. ``0-7,12``.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial

from iocs_agent.node import AgentNode, PackedAgents
from iocs_agent.spin import LEAN_EXECUTOR, run_nodes


def parse_agents(text: str) -> list[int]:
    """``'0-2,5'`` -> ``[0, 1, 2, 5]``.

    Raises:
        ValueError: an empty list, a negative id, a reversed range or an id given twice.
    """
    out: list[int] = []
    for part in (p.strip() for p in text.split(',')):
        if not part:
            continue
        first, sep, last = part.partition('-')
        try:
            ids = range(int(first), int(last) + 1) if sep else [int(first)]
        except ValueError:
            raise ValueError(f'--agents: {part!r} is not an agent id or a range A-B') from None
        if sep and int(last) < int(first):
            raise ValueError(f'--agents: range {part!r} is reversed')
        out.extend(ids)
    if not out:
        raise ValueError('--agents: no agent given')
    if min(out) < 0:
        raise ValueError(f'--agents: agent ids are >= 0, got {min(out)}')
    if len(set(out)) != len(out):
        raise ValueError(f'--agents: an agent is given twice in {text!r}')
    return out


def format_agents(ids: list[int]) -> str:
    """The ``--agents`` argument of ``ids`` (the inverse of :func:`parse_agents`)."""
    return ','.join(str(i) for i in ids)


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if args is None else args)
    split = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    own, ros = argv[:split], argv[split:]
    parser = argparse.ArgumentParser(prog='iocs-agent-pack', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--agents', required=True, help='agent ids, e.g. 0,1,2 or 0-7')
    options = parser.parse_args(own)
    try:
        ids = parse_agents(options.agents)
    except ValueError as exc:
        parser.error(str(exc))
    pack = PackedAgents(ids)
    return run_nodes([partial(AgentNode, agent_id=i, pack=pack) for i in ids], 'iocs-agent-pack', ros,
                     executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())

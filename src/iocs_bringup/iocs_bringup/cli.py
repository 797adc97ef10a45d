"""The ``iocs`` command.

    iocs run SCENARIO [--mode free] [--set control.iocs=false] [--seed 3] [--output runs]
    iocs check SCENARIO        validate a scenario and print it in SI units
    iocs reproduce [--quick]   the paper's experiments: report.md, report.json, figures
    iocs analyze BAG...        metrics, figures and an animation of each recorded run
    iocs compare BAG BAG...    runs side by side, CMAE against the first
    iocs replay BAG            republish a recording with its timing (--rate, --start, --loop, --topics,
                               --wait-for TOPIC: first wait until TOPIC has a subscriber)
    iocs view                  live view of a running system (web page on 127.0.0.1:8765, RViz markers)
    iocs host --agents 2,3 --domain-id D --interface IF
                               run some agents of a run started elsewhere with --remote-agents (docs/network.md)

SCENARIO is a YAML path or the name of a file in config/scenarios (``paper_static``). Exit codes of
``run``: 0 converged, 1 not converged, 2 bad scenario or a failed process, 130 interrupted.
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

from iocs_agent.scenario import Scenario, ScenarioError, load_scenario
from iocs_agent.units import m_to_px
from iocs_bringup.orchestrator import EXIT_ERROR, RunResult, run
from iocs_bringup.rig import config_dir


def resolve_scenario(name: str) -> Path:
    """A scenario path, or a name looked up in ``config/scenarios``.

    Raises:
        ScenarioError: neither exists; the message lists the known names and the closest ones.
    """
    path = Path(name)
    try:
        exists = path.exists()
    except OSError as exc:  # e.g. a name longer than the file system allows
        raise ScenarioError(f'{name[:80]}...: {exc.strerror}') from None
    if exists:
        return path
    folder = config_dir() / 'scenarios'
    candidate = folder / f'{name}.yaml'
    if candidate.exists() and path.suffix not in ('.yaml', '.yml'):
        return candidate
    known = sorted(p.stem for p in folder.glob('*.yaml'))
    close = difflib.get_close_matches(path.stem, known, n=3, cutoff=0.5)
    hint = f'did you mean {" or ".join(close)}? ' if close else ''
    raise ScenarioError(f'{name}: no such scenario file or name; {hint}known names: {", ".join(known)} '
                        f'(in {folder})')


def parse_agent_list(text: str) -> tuple[int, ...]:
    """``'1,2'`` -> ``(1, 2)``. Raises ValueError for anything but comma-separated non-negative integers."""
    try:
        agents = tuple(int(a) for a in text.split(',') if a.strip())
    except ValueError:
        raise ValueError(f'{text!r}: agents are comma-separated ids, e.g. 1,2') from None
    if not agents or any(a < 0 for a in agents) or len(set(agents)) != len(agents):
        raise ValueError(f'{text!r}: agents are comma-separated distinct ids >= 0, e.g. 1,2')
    return agents


def parse_parameters(values: list[str]) -> dict[str, object]:
    """``['stale_after=0.5']`` -> ``{'stale_after': 0.5}`` (values parsed as YAML)."""
    import yaml

    out: dict[str, object] = {}
    for value in values:
        name, sep, text = value.partition('=')
        if not sep or not name:
            raise ValueError(f'{value!r}: a parameter is NAME=VALUE, e.g. stale_after=0.5')
        out[name] = yaml.safe_load(text)
    return out


def parse_remote_agents(values: list[str]) -> dict[int, str]:
    """``['pi-a:1,2', '3']`` -> ``{1: 'pi-a', 2: 'pi-a', 3: ''}`` (agent -> the host it comes from)."""
    out: dict[int, str] = {}
    for value in values:
        host, sep, agents = value.rpartition(':')
        for agent in parse_agent_list(agents if sep else value):
            if agent in out:
                raise ValueError(f'agent {agent} is named twice in --remote-agents')
            out[agent] = host
    return out


RUN_DISCOVERY = ('auto', 'simple', 'server')
HOST_DISCOVERY = ('simple',)


def _discovery_mode(modes: tuple[str, ...]) -> Callable[[str], str]:
    """An argparse type: one of ``modes`` or ``ADDRESS:PORT`` of a discovery server."""
    from iocs_bringup.rig import is_server_address

    def parse(text: str) -> str:
        if text in modes or is_server_address(text):
            return text
        raise argparse.ArgumentTypeError(f'{text!r}: one of {", ".join(modes)} or ADDRESS:PORT of a discovery server')
    return parse


def _add_discovery(parser: argparse.ArgumentParser, run: bool) -> None:
    """The discovery flags, the same for ``iocs run`` and ``iocs host`` (docs/network.md): where (range,
    interface), how (multicast, or a discovery server) and whether shared memory is used."""
    parser.add_argument('--discovery-range', default=os.environ.get('IOCS_DISCOVERY_RANGE', 'LOCALHOST'),
                        choices=('LOCALHOST', 'SUBNET', 'OFF', 'SYSTEM_DEFAULT'),
                        help='ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this machine only)')
    parser.add_argument('--interface', default='', metavar='IF',
                        help='DDS discovery and data on this network interface only (UDP; implies SUBNET there)')
    if run:
        parser.add_argument('--discovery', type=_discovery_mode(RUN_DISCOVERY), default='auto',
                            metavar='auto|simple|server|ADDRESS:PORT',
                            help='how participants find each other. auto (default): multicast (simple), or a '
                                 'discovery server of the run when LOCALHOST discovery would have more than 32 '
                                 'processes; simple: never a server; server: always one, on --interface IF if '
                                 'given (other machines then use --discovery ADDRESS:PORT), else on 127.0.0.1; '
                                 'ADDRESS:PORT: the discovery server someone else runs (docs/network.md)')
    else:
        parser.add_argument('--discovery', type=_discovery_mode(HOST_DISCOVERY), default='simple',
                            metavar='simple|ADDRESS:PORT',
                            help="simple (default): multicast; ADDRESS:PORT: the run's discovery server (the one "
                                 '`iocs run --discovery server --interface IF` prints, or your own)')
    parser.add_argument('--udp-only', action='store_true',
                        help='no shared memory between local processes (every message a UDP packet)')


def _discovery(args: argparse.Namespace) -> dict[str, object]:
    return {'discovery_range': args.discovery_range, 'interface': args.interface, 'discovery': args.discovery,
            'udp_only': args.udp_only}


def _host(args: argparse.Namespace) -> int:
    from iocs_bringup.host import HostOptions, serve
    from iocs_bringup.processes import Discovery

    options = HostOptions(
        agents=parse_agent_list(args.agents), domain_id=args.domain_id,
        discovery=Discovery(args.discovery_range, args.interface, '' if args.discovery == 'simple' else args.discovery,
                            args.udp_only),
        name=args.name, scenario_file=resolve_scenario(args.scenario) if args.scenario else None,
        hardware=args.hardware, camera=args.camera, camera_file=args.camera_file, hardware_file=args.hardware_file,
        output_dir=Path(args.output), once=args.once, restart=args.restart, wait_timeout=args.wait_timeout,
        agent_parameters=parse_parameters(args.agent_param))
    return serve(options, lambda line: print(line, file=sys.stderr, flush=True))


def _verdict(result: RunResult) -> str:
    if result.reason.startswith('error'):
        return 'FAILED'
    if result.reason == 'interrupted':
        return 'INTERRUPTED'
    return 'CONVERGED' if result.converged else 'NOT CONVERGED'


def format_summary(result: RunResult) -> str:
    """The human-readable summary of a run; every tick says what it is counted from."""
    from iocs_bringup.analysis import tick_phrase

    mpp = result.metres_per_pixel
    converged = '-'
    if result.converged and result.at_convergence:
        # The tracker counts convergence from the last phase's start; its snapshot's tick is the run's.
        converged = tick_phrase(result.converged_tick, result.at_convergence['tick'] - result.converged_tick)
    lines = [
        f'scenario      {result.scenario} ({result.mode})',
        f'result        {_verdict(result)} ({result.reason})',
        f'converged at  {converged}',
    ]
    if len(result.phase_ticks) > 1:
        lines.append('in the box    ' + ', '.join(f'phase {k} {t} ticks after its start'
                                                   for k, t in sorted(result.phase_ticks.items())))
    lines += [
        f'last tick     {result.ticks} of the run, after {result.wall_time:.1f} s wall',
        f'max excursion {result.max_excursion_m:.3f} m outside the arena',
    ]
    if result.stalls:
        lines.append('stalled at    ' + ', '.join(f'tick {k}' for k in result.stalls)
                     + (' (deadlocked at the end: no progress, no motion)' if result.deadlocked else ' (moved on)'))
    snap = result.at_convergence or result.final
    if snap:
        label = 'at convergence' if result.at_convergence else 'at the last tick'
        lines.append(f'errors {label} (tick {snap["tick"]} of the run):')
        lines.append('  agent   position [m]   [px]    heading [rad]')
        for i, (p, h) in enumerate(zip(snap['position_error_m'], snap['heading_error_rad'], strict=True)):
            lines.append(f'  {i:5d}   {p:12.4f}   {float(m_to_px(p, mpp)):6.2f}    {h:+.4f}')
    for k, event in enumerate(result.events):
        lines.append(f'{"events" if k == 0 else "":14s}{event}')
    lines.append(f'bag           {result.bag_path or "(not recorded)"}')
    lines.append(f'run dir       {result.run_dir} (summary.json, logs/)')
    return '\n'.join(lines)


def _describe(scenario: Scenario) -> str:
    f = scenario.formation
    return json.dumps({
        'name': scenario.name,
        'agents': f.num_agents,
        'edges (observer, observed)': f.edges,
        'phases': [{'start_tick': p.start_tick, 'desired_m': p.desired.tolist()} for p in f.phases],
        'control': {k: (v.value if hasattr(v, 'value') else v) for k, v in vars(scenario.control).items()
                    if k != 'gains'} | {'gains': vars(scenario.control.gains)},
        'run': vars(scenario.run),
    }, indent=2, default=str)


def bag_of(path: str | Path) -> Path:
    """A bag directory or .mcap file as given, or the ``bag/`` of a run directory."""
    path = Path(path)
    return path / 'bag' if (path / 'bag').is_dir() else path


def _analyze_one(bag: Path, out: Path, animate: bool) -> None:
    from iocs_bringup.analysis import analyze, summary_markdown, tick_phrase, write_json
    from iocs_bringup.bagread import extract_run, read_bag
    from iocs_bringup.plots import animation, figures

    result = analyze(extract_run(read_bag(bag)))
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / 'summary.json', result.summary)
    (out / 'summary.md').write_text(summary_markdown(result))
    names = figures(result, out)
    if animate:
        names.append(animation(result, out / 'animation.gif').name)
    s = result.summary
    if s['note']:
        print(s['note'])
    verdict = ('converged at ' + tick_phrase(s['converged_tick'], s['last_phase_start_tick']) if s['converged']
               else 'not converged')
    print(f'{s["scenario"] or bag}: {verdict} ({s["ticks_recorded"]} ticks recorded)')
    print(f'wrote {out}/summary.md, summary.json, ' + ', '.join(names))


def _analyze(args: argparse.Namespace) -> int:
    from iocs_bringup.bag import BagError

    bags = [bag_of(b) for b in args.bags]
    if args.output and len(bags) > 1:
        print('iocs: --output takes one bag; with several, each goes to its own <run dir>/analysis',
              file=sys.stderr)
        return EXIT_ERROR
    failed = 0
    for bag in bags:
        out = Path(args.output) if args.output else (bag if bag.is_dir() else bag.parent).parent / 'analysis'
        try:
            _analyze_one(bag, out, not args.no_animation)
        except (BagError, ValueError) as exc:
            print(f'iocs: {bag}: {exc}', file=sys.stderr)
            failed += 1
    if len(bags) > 1:
        print(f'analysed {len(bags) - failed} of {len(bags)} bags')
    return EXIT_ERROR if failed else 0


def _compare(args: argparse.Namespace) -> int:
    from iocs_bringup.analysis import analyze, compare, compare_markdown, write_json
    from iocs_bringup.bagread import extract_run, read_bag

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    result = compare([analyze(extract_run(read_bag(bag_of(b)))) for b in args.bags])
    write_json(out / 'compare.json', result)
    text = compare_markdown(result)
    (out / 'compare.md').write_text(text)
    print(text)
    print(f'wrote {out}/compare.md and compare.json')
    return 0


def _replay(args: argparse.Namespace) -> int:
    from iocs_bringup import replay

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    ros = ['--ros-args', '-p', f'bag:={args.bag}', '-p', f'rate:={args.rate}', '-p', f'start_offset:={args.start}',
           '-p', f'loop:={str(args.loop).lower()}', '-p', f'clock:={str(not args.no_clock).lower()}',
           '-p', f'delay:={args.delay}', '-p', f'wait_timeout:={args.wait_timeout}']
    if args.topics:
        ros += ['-p', 'topics:=[' + ','.join(args.topics) + ']']
    if args.wait_for is not None:
        ros += ['-p', 'wait_for:=[' + ','.join(f"'{t}'" for t in args.wait_for or ['*']) + ']']  # YAML: quote *
    return replay.main(ros)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='iocs', description='IOCS formation control on ROS 2.')
    sub = parser.add_subparsers(dest='command', required=True)
    p_run = sub.add_parser('run', help='run a scenario: sim, one process per agent, recorder')
    p_run.add_argument('scenario', help='scenario YAML, or a name in config/scenarios')
    p_run.add_argument('--mode', choices=('lockstep', 'free'), help='override run.mode')
    p_run.add_argument('--set', dest='overrides', action='append', default=[], metavar='SECTION.KEY=VALUE',
                       help='override a scenario value (repeatable), e.g. control.iocs=false')
    p_run.add_argument('--seed', type=int, help='initial-pose seed (default: the scenario\'s)')
    p_run.add_argument('--output', default='runs', help='where run directories go (default: runs)')
    p_run.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free domain, claimed for this run)')
    _add_discovery(p_run, run=True)
    p_run.add_argument('--remote-agents', action='append', default=[], metavar='[HOST:]AGENTS',
                       help='agents that `iocs host` runs on another machine, e.g. pi-a:1,2 (repeatable)')
    p_run.add_argument('--remote-timeout', type=float, default=120.0,
                       help='seconds to wait for the remote agents (default 120)')
    p_run.add_argument('--restart', action='store_true',
                       help='free-running: restart an agent process that dies (it rejoins from its pose)')
    p_run.add_argument('--no-record', action='store_true', help='do not write a bag')
    p_run.add_argument('--json', action='store_true', help='print the summary as JSON')
    p_run.add_argument('--hardware', choices=('sim', 'emulated', 'epuck'), default='sim',
                       help='sim (default), emulated e-pucks on ptys, or real e-pucks (--hardware-file)')
    p_run.add_argument('--hardware-file', help='robots for --hardware epuck (default config/hardware/epuck.yaml)')
    p_run.add_argument('--camera', action='store_true',
                       help='close the loop through a rendered camera and the vision node (sim or emulated robots; '
                            "the scenario's run.mode)")
    p_run.add_argument('--camera-file', help='camera settings (default config/camera/rendered.yaml with --camera, '
                                             'config/camera/webcam.yaml with --hardware epuck; "external" there: '
                                             'no vision node, poses from your own camera node)')
    p_run.add_argument('--view', action='store_true', help='live view: a web page on 127.0.0.1 and RViz markers')
    p_run.add_argument('--view-port', type=int, default=8765, help='port of the live view (default 8765)')
    p_run.add_argument('--pack', type=int, default=1, metavar='K',
                       help='K agents per process, each still its own node (default 1: one process per agent; '
                            'remote agents are not packed)')
    p_host = sub.add_parser('host', help='run some agents of a run that `iocs run --remote-agents` started elsewhere')
    p_host.add_argument('--agents', required=True, help='the agents to run here, e.g. 1,2')
    p_host.add_argument('--domain-id', type=int, required=True, help="the run's ROS_DOMAIN_ID")
    _add_discovery(p_host, run=False)
    p_host.add_argument('--name', default='', help="this host's name in logs (default: the host name)")
    p_host.add_argument('--scenario', help="use this scenario file instead of the run's /iocs/scenario")
    p_host.add_argument('--hardware', choices=('sim', 'emulated', 'epuck'), default='sim',
                        help="the run's --hardware (who publishes the poses)")
    p_host.add_argument('--camera', action='store_true', help="the run's --camera")
    p_host.add_argument('--camera-file', help="the run's --camera-file")
    p_host.add_argument('--hardware-file', help="the run's --hardware-file")
    p_host.add_argument('--output', default='runs', help='where host directories go (default: runs)')
    p_host.add_argument('--once', action='store_true', help='exit after one run')
    p_host.add_argument('--restart', action='store_true', help='restart an agent process that dies')
    p_host.add_argument('--agent-param', action='append', default=[], metavar='NAME=VALUE',
                        help='a ROS parameter of the agents started here (repeatable), e.g. stale_after=0.5')
    p_host.add_argument('--wait-timeout', type=float, help='give up when no run appears within this many seconds')
    p_view = sub.add_parser('view', help='live view of a running system: web page and /iocs/markers')
    p_view.add_argument('--port', type=int, default=8765)
    p_view.add_argument('--domain-id', type=int, help="ROS_DOMAIN_ID of the run to watch (default: the environment's)")
    p_rep = sub.add_parser('reproduce', help="run the paper's experiments, write a report and figures")
    p_rep.add_argument('--output', default='reproduce', help='report directory (default: reproduce)')
    p_rep.add_argument('--quick', action='store_true', help='small sizes (seconds), for tests and a first look')
    p_rep.add_argument('--workers', type=int, default=2, help='processes for the lambda sweep (default 2)')
    p_rep.add_argument('--rounds-c', type=int, help='rounds per N and lambda in the sweep (default 1000)')
    p_rep.add_argument('--rounds-safety', type=int, help='random starts per case of the safety table (default 1000; '
                                                        'about 300 s of CPU for 1000)')
    p_an = sub.add_parser('analyze', help='metrics, figures and an animation of recorded runs')
    p_an.add_argument('bags', nargs='+', metavar='BAG',
                      help='bag directories (or .mcap files, or run directories); each is analysed on its own')
    p_an.add_argument('--output', help='where to write, with one bag (default: <run dir>/analysis of each bag)')
    p_an.add_argument('--no-animation', action='store_true', help='skip the GIF')
    p_cmp = sub.add_parser('compare', help='metrics of several runs side by side, CMAE against the first')
    p_cmp.add_argument('bags', nargs='+', metavar='BAG', help='bag directories (or .mcap files, or run directories)')
    p_cmp.add_argument('--output', default='compare', help='where to write (default: compare)')
    p_rp = sub.add_parser('replay', help='republish a recorded run into ROS with its timing')
    p_rp.add_argument('bag')
    p_rp.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1.0)')
    p_rp.add_argument('--start', type=float, default=0.0, help='seconds of the recording to skip')
    p_rp.add_argument('--loop', action='store_true')
    p_rp.add_argument('--topics', nargs='+', default=[], help='only these topics')
    p_rp.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    p_rp.add_argument('--wait-for', nargs='*', metavar='TOPIC',
                      help='before the first message, wait until each TOPIC (default: every played topic) has a '
                           'matched subscriber')
    p_rp.add_argument('--wait-timeout', type=float, default=60.0,
                      help='seconds --wait-for waits before giving up with exit code 2 (default 60; 0: for ever)')
    p_rp.add_argument('--delay', type=float, default=0.5,
                      help='seconds before playing, after --wait-for (default 0.5)')
    p_rp.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: the environment\'s)')
    p_check = sub.add_parser('check', help='validate a scenario and print it in SI units')
    p_check.add_argument('scenario')
    p_check.add_argument('--set', dest='overrides', action='append', default=[])
    args = parser.parse_args(argv)

    if args.command in ('analyze', 'compare'):
        from iocs_bringup.bag import BagError
        try:
            return _analyze(args) if args.command == 'analyze' else _compare(args)
        except BagError as exc:
            print(f'iocs: {exc}', file=sys.stderr)
            return EXIT_ERROR
    if args.command == 'replay':
        return _replay(args)
    if args.command == 'host':
        try:
            return _host(args)
        except (ScenarioError, ValueError) as exc:
            print(f'iocs host: {exc}', file=sys.stderr)
            return EXIT_ERROR
    if args.command == 'view':
        from iocs_bringup import live
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        if args.domain_id is not None:
            os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
        return live.main(['--ros-args', '-p', f'port:={args.port}'])
    if args.command == 'reproduce':
        from iocs_sim.report import reproduce
        reproduce(args.output, config_dir(), quick=args.quick, workers=args.workers, rounds_c=args.rounds_c,
                  rounds_safety=args.rounds_safety, show=lambda line: print(line))
        return 0
    overrides = list(args.overrides)
    if getattr(args, 'mode', None):
        overrides.append(f'run.mode={args.mode}')
    try:
        path = resolve_scenario(args.scenario)
        if args.command == 'check':
            print(_describe(load_scenario(path, overrides)))
            return 0
        result = run(path, overrides, output_dir=args.output, domain_id=args.domain_id,
                     record=not args.no_record, seed=args.seed,
                     view_port=args.view_port if args.view else None, hardware=args.hardware,
                     hardware_file=args.hardware_file, camera=args.camera, camera_file=args.camera_file,
                     remote_agents=parse_remote_agents(args.remote_agents), remote_timeout=args.remote_timeout,
                     restart=args.restart, pack=args.pack, **_discovery(args))
    except ScenarioError as exc:
        print(f'iocs: invalid scenario: {exc}', file=sys.stderr)
        return EXIT_ERROR
    except ValueError as exc:
        print(f'iocs: {exc}', file=sys.stderr)
        return EXIT_ERROR
    print(file=sys.stderr)
    if args.json:
        from dataclasses import asdict
        print(json.dumps(asdict(result), indent=2))
    else:
        print(format_summary(result))
    return result.exit_code


if __name__ == '__main__':
    sys.exit(main())

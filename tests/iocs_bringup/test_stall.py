"""When the orchestrator calls a free-running run stalled: on the poses' own ticks, so that a monitor
that is seconds behind the poses (a loaded machine at start-up) is not taken for stalled robots."""

from types import SimpleNamespace

from iocs_bringup.orchestrator import _Execution

LIMIT = 5.0
DT = 0.02


class Monitor(SimpleNamespace):
    def silent_agents(self, now: float, since: float, after: float = 1.0) -> list[int]:
        return [i for i, t in self.last_pose.items() if now - max(t, since) > after]


def stall(monitor: Monitor, now: float, last_tick: int, last_tick_time: float = 0.0, t0: float = 0.0,
          mode: str = 'free', last_error: str = '') -> str:
    scenario = SimpleNamespace(run=SimpleNamespace(mode=mode), control=SimpleNamespace(dt=DT))
    execution = SimpleNamespace(stall_timeout=LIMIT, rig=SimpleNamespace(camera=False), scenario=scenario,
                                last_child_error=last_error)
    return _Execution._stall(execution, monitor, now, t0, last_tick, last_tick_time)


def monitor(now: float, newest_tick: int | None) -> Monitor:
    """Poses of four agents heard from t = 1 s until ``now``; the newest in-run tick taken is ``newest_tick``."""
    return Monitor(first_input_time=1.0, last_truth_time=now,
                   newest_ticks={} if newest_tick is None else dict.fromkeys(range(4), newest_tick),
                   last_pose={i: now for i in range(4)})


def test_a_monitor_still_working_through_poses_of_before_the_start_is_not_stalled():
    assert stall(monitor(now=60.0, newest_tick=None), now=60.0, last_tick=-1) == ''
    assert stall(monitor(now=60.0, newest_tick=40), now=60.0, last_tick=-1) == ''  # 0.8 s of poses, no tick yet


def test_poses_that_go_on_without_a_complete_tick_are_a_stall():
    reason = stall(monitor(now=60.0, newest_tick=int(3 * LIMIT / DT) + 10), now=60.0, last_tick=-1)
    assert reason.startswith('no complete tick for 15 s of poses (last -1'), reason
    assert stall(monitor(now=60.0, newest_tick=1000 + int(3 * LIMIT / DT) - 10), now=60.0, last_tick=1000) == ''
    m = monitor(now=60.0, newest_tick=1000 + int(3 * LIMIT / DT) + 10)
    m.newest_ticks = {0: 1760, 1: 1000, 2: 1760, 3: 1760}
    reason = stall(m, now=60.0, last_tick=1000)
    assert reason.startswith('no complete tick for 15 s of poses (last 1000; newest tick per agent 0: 1760, 1: 1000'), \
        reason


def test_true_poses_that_stop_while_the_inputs_go_on_are_a_stall():
    m = monitor(now=60.0, newest_tick=500)
    m.last_truth_time = 60.0 - LIMIT - 1
    assert stall(m, now=60.0, last_tick=500) == 'no true pose for 5 s: the ground truth stopped arriving'
    m.last_truth_time = None
    assert stall(m, now=60.0, last_tick=-1).startswith('no true pose for 59 s since the first pose')
    assert stall(m, now=1.0 + 3 * LIMIT - 1, last_tick=-1) == ''


def test_an_agent_whose_poses_stop_is_named():
    m = monitor(now=60.0, newest_tick=2000)
    m.last_pose[2] = 60.0 - LIMIT - 1
    assert stall(m, now=60.0, last_tick=2000) == 'no pose of agent(s) 2 for 5 s from the pose source'


def test_a_lockstep_stall_names_the_last_error_of_the_logs():
    m = monitor(now=60.0, newest_tick=296)
    assert stall(m, now=60.0, last_tick=296, last_tick_time=56.0, mode='lockstep') == ''
    reason = stall(m, now=60.0, last_tick=296, last_tick_time=54.0, mode='lockstep')
    assert reason == ('no tick for 5 s in lock-step (last complete tick 296): an agent or the simulator stopped '
                      'answering (see logs/)')
    error = 'agents_32-63: [ERROR] [agent_56.iocs_agent]: dropped a pose of agent 56: outside the plausible region'
    reason = stall(m, now=60.0, last_tick=296, last_tick_time=54.0, mode='lockstep', last_error=error)
    assert reason.endswith(f'(the last error in logs/: {error})'), reason

"""The one world step of the simulator node and the batch simulator."""

import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS

from iocs_agent.kinematics import WheelLimits, integrate_unicycle
from iocs_agent.scenario import Arena, load_scenario
from iocs_sim.batch import simulate
from iocs_sim.world import World, outside_distance

LIMITS = WheelLimits(axle_length=0.053, max_wheel_speed=0.1288)


def test_a_plain_world_is_the_exact_unicycle():
    poses = np.array([[0.1, 0.2, 0.3], [0.5, 0.5, -2.0]])
    v, omega = np.array([0.4, -0.2]), np.array([3.0, 0.0])
    assert np.array_equal(World(0.02).step(poses, v, omega), integrate_unicycle(poses, v, omega, 0.02))


def test_saturation_keeps_the_turn_radius_and_the_wheel_limit():
    world = World(0.02, limits=LIMITS)
    v, omega = world.saturate(np.array([1.0]), np.array([10.0]))
    assert v[0] / omega[0] == pytest.approx(0.1)
    left, right = v - 0.5 * LIMITS.axle_length * omega, v + 0.5 * LIMITS.axle_length * omega
    assert max(abs(left[0]), abs(right[0])) == pytest.approx(LIMITS.max_wheel_speed)
    assert np.array_equal(world.step(np.zeros((1, 3)), [1.0], [10.0]), world.move(np.zeros((1, 3)), v, omega))


def test_bodies_never_overlap_after_a_step():
    world = World(0.02, body_radius=0.037)
    poses = np.array([[0.5, 0.5, 0.0], [0.6, 0.5, np.pi]])
    for _ in range(100):  # head on
        poses = world.step(poses, [0.3, 0.3], [0.0, 0.0])
        assert np.hypot(*(poses[0, :2] - poses[1, :2])) >= 2 * 0.037 - 1e-9


def test_walls_keep_the_body_inside_and_excursion_measures_the_centre():
    arena = Arena(1.6, 1.2)
    world = World(0.02, body_radius=0.037, arena=arena, walls=True)
    poses = np.array([[0.05, 0.6, np.pi]])
    for _ in range(50):
        poses = world.step(poses, [0.5], [0.0])
    assert poses[0, 0] == pytest.approx(0.037)
    assert world.excursion(poses) == 0.0
    free = World(0.02, arena=arena)
    out = free.step(np.array([[0.05, 0.6, np.pi]]), [5.0], [0.0])  # 0.1 m to the left of x = 0
    assert free.excursion(out) == pytest.approx(0.05)
    assert outside_distance(np.array([1.6 - 0.01, 0.6]), arena, margin=0.037) == pytest.approx(0.027)


def test_the_world_of_a_scenario_follows_its_run_settings():
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml', ['run.sim_collisions=true', 'arena.enforce_bounds=true'])
    world = World.of_scenario(sc)
    assert world.limits == sc.robot and world.body_radius == sc.body_radius == 0.037
    assert world.walls and world.arena == sc.arena and world.dt == sc.control.dt
    plain = World.of_scenario(load_scenario(SCENARIOS / 'paper_static.yaml'))
    assert plain.limits is None and plain.body_radius == 0.0 and not plain.walls


def test_batch_moves_robots_in_the_given_world():
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml', ['run.sim_collisions=true'])
    world = World.of_scenario(sc)
    init = sc.initial.draw(4, rounds=2, min_separation=0.08)
    res = simulate(sc.control, sc.formation, init, 300, sc.run.convergence_box, world=world, record=True)
    poses = res.poses[:, 0]
    for k in range(len(poses) - 1):  # every tick is exactly the world's step of the recorded command
        step = world.step(poses[k], res.commands[k, 0, :, 0], res.commands[k, 0, :, 1])
        assert np.allclose(step, poses[k + 1], atol=1e-12)
    with pytest.raises(ValueError, match='ticks every'):
        simulate(dataclasses.replace(sc.control, dt=0.01), sc.formation, init, 10, 0.01, world=world)


@pytest.mark.parametrize('bad', [dict(dt=0.0), dict(dt=float('nan')), dict(dt=0.02, body_radius=-1.0),
                                 dict(dt=0.02, walls=True)])
def test_bad_worlds_are_refused(bad):
    with pytest.raises(ValueError):
        World(**bad)

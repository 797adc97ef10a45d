"""The control law against values worked out by hand (method.md sections 2-3)."""

import dataclasses
import math

import numpy as np
import pytest

from iocs_agent.law import (
    ControlParams,
    Reference,
    Strategy,
    controlled_point,
    initial_state,
    observe,
    published_psi,
    relative_measurements,
    step,
)

PARAMS = ControlParams(update_step=0.0025, dead_zone=1e-9)  # Table 1 gains, dt = 0.02


def test_relative_measurements_in_the_body_frame():
    own = np.array([1.0, 0.0, math.pi / 2])  # facing +y
    nbr = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, math.pi]])
    z, eta = relative_measurements(own, nbr)
    # The origin is 1 m to the robot's right (-y body), the second neighbour 2 m ahead.
    assert z == pytest.approx(np.array([[0.0, 1.0], [2.0, 0.0]]), abs=1e-15)
    assert eta == pytest.approx([-math.pi / 2, math.pi / 2])


def test_initial_state_leader_and_follower():
    poses = np.array([[0.2, 0.3, 0.4], [1.0, 1.0, -2.0]])
    s = initial_state(PARAMS, poses, np.array([True, False]))
    assert s.psi == pytest.approx([0.4, 0.0])  # leader: m-frame = common frame; follower: = body frame
    assert s.position_estimate == pytest.approx(poses[:, :2])
    assert np.all(s.intermediate_point == 0) and np.all(s.held_target == 0)


def two_agent_tick(params):
    """Leader at the origin facing +x; follower at (1, 0) facing +y, desired at (0, 1)."""
    leader_pose = np.array([0.0, 0.0, 0.0])
    follower_pose = np.array([1.0, 0.0, math.pi / 2])
    leader = initial_state(params, leader_pose, True)
    follower = initial_state(params, follower_pose, False)
    z, eta = relative_measurements(follower_pose, leader_pose[None])
    return follower, follower_pose, leader, z, eta


def test_two_agents_first_tick_by_hand():
    follower, _, leader, z, eta = two_agent_tick(PARAMS)
    # z = (0, 1) (leader to the left), eta = -pi/2, y = z (psi = 0, r = 0)
    # u = 4((0,1) - (1,0)) = (-4, 4); consensus = 5((0,0) - (1,0) - (0,1)) = (-5, -5)
    # p_hat' = (1,0) + 0.02 (-9, -1) = (0.82, -0.02); turn = 0.02*5*sin(-pi/2) = -0.1
    # r = 0: the candidate is 0, no update, d = 0: dead zone; r' = 0.02 R(0) u = (-0.08, 0.08)
    new, v, omega = step(PARAMS, follower, z, eta, leader.position_estimate[None], published_psi(PARAMS, leader)[None],
                         [True], [0.0, 1.0])
    assert new.position_estimate == pytest.approx([0.82, -0.02])
    assert new.pending_turn == pytest.approx(-0.1)
    assert new.intermediate_point == pytest.approx([-0.08, 0.08])
    assert (v, omega) == (0.0, 0.0)


def test_two_agents_second_tick_by_hand():
    follower, pose, leader, z, eta = two_agent_tick(PARAMS)
    follower, _, _ = step(PARAMS, follower, z, eta, leader.position_estimate[None], [0.0], [True], [0.0, 1.0])
    follower = observe(PARAMS, follower, pose)  # the robot did not move
    # psi = 0 + 0 - (-0.1) = 0.1: the m-frame turned towards the leader's (0), the body did not.
    assert follower.psi == pytest.approx(0.1)
    _, v, omega = step(PARAMS, follower, z, eta, leader.position_estimate[None], [0.0], [True], [0.0, 1.0])
    # r = (-0.08, 0.08), bearing 3pi/4; delta = 3pi/4 + 0.1; the candidate has bearing -pi/2 + 0.1 and
    # length 0.08 sqrt 2: v = 4 |c| cos(-pi/2 + 0.1), omega = 25 sin(-pi/2 + 0.1)
    d = 0.08 * math.sqrt(2)
    assert v == pytest.approx(4 * d * math.sin(0.1))
    assert omega == pytest.approx(-25 * math.cos(0.1))


def test_observe_carries_world_fixed_points_into_the_new_body_frame():
    s = initial_state(PARAMS, [0.0, 0.0, 0.0], False)
    s = dataclasses.replace(s, intermediate_point=np.array([1.0, 0.0]), held_target=np.array([0.0, 1.0]),
                            pending_turn=np.array(0.25))
    moved = observe(PARAMS, s, [1.0, 1.0, math.pi / 2])
    # World points (1, 0) and (0, 1), seen from (1, 1) facing +y.
    assert moved.intermediate_point == pytest.approx([-1.0, 0.0])
    assert moved.held_target == pytest.approx([0.0, 1.0])
    assert moved.psi == pytest.approx(math.pi / 2 - 0.25)
    assert moved.pending_turn == 0.0


def test_leader_estimate_and_virtual_point_go_straight_to_the_goal():
    params = PARAMS
    pose = np.array([0.1, 0.2, 0.8])
    goal = np.array([0.5, 0.4])
    s = initial_state(params, pose, True)
    empty = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    for k in range(1, 40):
        if k > 1:
            s = observe(params, s, pose)
        s, _, _ = step(params, s, *empty, goal)
        expected = goal + (1 - params.gains.k_p * params.dt) ** k * (pose[:2] - goal)
        assert s.position_estimate == pytest.approx(expected)
        # The leader's intermediate frame is the world frame: its virtual point, seen in the world,
        # is its estimate.
        world_point = pose[:2] + np.array([[math.cos(pose[2]), -math.sin(pose[2])],
                                           [math.sin(pose[2]), math.cos(pose[2])]]) @ s.intermediate_point
        assert world_point == pytest.approx(s.position_estimate)
        assert s.pending_turn == 0.0


def test_without_iocs_the_published_psi_is_zero_and_the_frame_is_the_body():
    params = dataclasses.replace(PARAMS, iocs=False)
    follower, _, leader, z, eta = two_agent_tick(params)
    follower = dataclasses.replace(follower, psi=np.array(0.3))
    assert published_psi(params, follower) == 0.0
    new, _, _ = step(params, follower, z, eta, leader.position_estimate[None], [0.0], [True], [0.0, 1.0])
    # Raw relative heading: turn = dt k_theta sin(eta) regardless of psi.
    assert new.pending_turn == pytest.approx(0.1 * math.sin(-math.pi / 2))
    # The virtual point moves along body axes: r' = dt u.
    assert new.intermediate_point == pytest.approx([-0.08, 0.08])


def test_update_step_holds_the_target_until_the_candidate_moves_far_enough():
    params = dataclasses.replace(PARAMS, update_step=0.05)
    s = initial_state(params, [0.0, 0.0, 0.0], False)
    s = dataclasses.replace(s, intermediate_point=np.array([0.04, 0.0]))  # candidate (0.04, 0), psi = 0
    none = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    held, v, omega = step(params, s, *none, [0.0, 0.0])
    assert np.all(held.held_target == 0) and v == 0.0  # 0.04 < lambda: nothing to drive to
    s = dataclasses.replace(s, intermediate_point=np.array([0.06, 0.0]))
    held, v, omega = step(params, s, *none, [0.0, 0.0])
    assert held.held_target == pytest.approx([0.06, 0.0])
    assert v == pytest.approx(4 * 0.06) and omega == pytest.approx(0.0)


def test_clipped_reference_bounds_the_rotation():
    s = initial_state(PARAMS, [0.0, 0.0, 0.0], False)
    s = dataclasses.replace(s, intermediate_point=np.array([-0.1, 0.01]))  # target behind
    none = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    faithful, _, _ = step(PARAMS, s, *none, [0.0, 0.0])
    clipped, _, _ = step(dataclasses.replace(PARAMS, reference=Reference.CLIPPED), s, *none, [0.0, 0.0])
    beta = math.atan2(0.01, -0.1)
    assert math.atan2(*faithful.held_target[::-1]) == pytest.approx(math.remainder(2 * beta, 2 * math.pi))
    assert math.atan2(*clipped.held_target[::-1]) == pytest.approx(math.remainder(beta + math.pi / 2, 2 * math.pi))


def turn_in_place_step(target, psi=0.0):
    s = initial_state(PARAMS, [0.0, 0.0, 0.0], False)
    s = dataclasses.replace(s, intermediate_point=np.array(target), psi=np.array(psi))
    none = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    params = dataclasses.replace(PARAMS, reference=Reference.TURN_IN_PLACE)
    return step(params, s, *none, [0.0, 0.0]), step(PARAMS, s, *none, [0.0, 0.0])


def test_turn_in_place_aims_at_a_target_behind_the_desired_heading_and_turns_on_the_spot():
    # Target behind-left (bearing ~174 deg, psi = 0: the m-frame is the body frame): eq. 21 would rotate
    # it by ~174 deg (a loop); turn in place keeps it, and the robot turns left at the full rate.
    (held, v, omega), _ = turn_in_place_step([-0.1, 0.01])
    assert held.held_target == pytest.approx([-0.1, 0.01])
    assert v == 0.0 and omega == PARAMS.gains.k_omega
    (_, v, omega), _ = turn_in_place_step([-0.1, -0.01])
    assert v == 0.0 and omega == -PARAMS.gains.k_omega


def test_turn_in_place_is_eq_21_for_targets_ahead_of_the_desired_heading():
    # bearing 30 deg, psi = 0.2: rotation 30 deg + 0.2 rad < 90 deg, the paper's candidate.
    target = [0.1 * math.cos(math.pi / 6), 0.1 * math.sin(math.pi / 6)]
    (tip, v_tip, omega_tip), (faithful, v, omega) = turn_in_place_step(target, psi=0.2)
    assert np.array_equal(tip.held_target, faithful.held_target)
    assert (v_tip, omega_tip) == (v, omega)
    # A held target ahead but beyond 90 deg of rotation: straight at it, by eq. 22 (cos > 0).
    (tip, v, omega), _ = turn_in_place_step([0.1, 0.02], psi=2.0)
    assert tip.held_target == pytest.approx([0.1, 0.02])
    alpha = math.atan2(0.02, 0.1)
    assert v == pytest.approx(4 * math.hypot(0.1, 0.02) * math.cos(alpha))
    assert omega == pytest.approx(25 * math.sin(alpha))


def test_saturation_limits_the_command():
    from iocs_agent.kinematics import WheelLimits, twist_to_wheels
    limits = WheelLimits(0.053, 0.1288)
    params = dataclasses.replace(PARAMS, wheel_limits=limits)
    s = dataclasses.replace(initial_state(params, [0.0, 0.0, 0.0], False), intermediate_point=np.array([1.0, 0.5]))
    none = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    _, v, omega = step(params, s, *none, [0.0, 0.0])
    assert max(abs(w) for w in twist_to_wheels(v, omega, 0.053)) == pytest.approx(0.1288)


def test_nid_drives_the_point_ahead_of_the_robot():
    params = dataclasses.replace(PARAMS, strategy=Strategy.NID, nid_offset=0.1)
    pose = np.array([0.0, 0.0, 0.0])
    assert controlled_point(params, pose) == pytest.approx([0.1, 0.0])
    s = initial_state(params, pose, True)
    none = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    _, v, omega = step(params, s, *none, [0.1, 0.05])
    # u = 4 (0, 0.05) = (0, 0.2): purely sideways for the point, so v = 0 and omega = 0.2 / l.
    assert v == pytest.approx(0.0) and omega == pytest.approx(2.0)


def test_padding_slots_are_ignored():
    follower, _, leader, z, eta = two_agent_tick(PARAMS)
    one, _, _ = step(PARAMS, follower, z, eta, leader.position_estimate[None], [0.0], [True], [0.0, 1.0])
    padded, _, _ = step(PARAMS, follower, np.vstack([z, [[9.0, 9.0]]]), np.append(eta, 2.0),
                        np.vstack([leader.position_estimate[None], [[5.0, 5.0]]]), [0.0, 1.0], [True, False],
                        [0.0, 1.0])
    assert padded.position_estimate == pytest.approx(one.position_estimate)
    assert padded.pending_turn == pytest.approx(one.pending_turn)


@pytest.mark.parametrize(('kwargs', 'field'), [
    ({'dt': 0.0}, 'dt'), ({'update_step': -1.0}, 'update_step'), ({'dt': float('nan')}, 'dt'),
    ({'strategy': 'holonomic'}, 'strategy'), ({'reference': 'wide'}, 'reference'),
])
def test_params_are_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ControlParams(**kwargs)

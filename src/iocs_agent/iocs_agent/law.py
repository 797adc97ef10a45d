"""The control law of one agent: OAFC in the intermediate frame (HSCL), IOCS, and the NCS.

Pure numpy, no ROS. Every function broadcasts over leading axes, so the same code runs one agent in
its ROS node (leading shape ``()``, neighbour axis ``K = deg_i``) and many agents of many rounds in
the batch simulator (leading shape ``(rounds, N)``, neighbours padded to ``K = max deg`` with a mask).

Frames and symbols follow ``shared/design/method.md``: body frame ``n`` (heading theta_i), intermediate
frame ``m`` (heading theta_m,i), common frame ``c``. ``psi_i = wrap(theta_i - theta_m,i)``. Lengths are in
metres, angles in radians, time in seconds. One control tick is::

    state = observe(params, state, pose_k)          # odometry since tick k-1, psi_i(k)
    publish (state.position_estimate, published_psi(params, state)) to the neighbours
    state, v, omega = step(params, state, measurements and neighbour messages of tick k, goal)
    apply (v, omega) for dt

The first pose comes through :func:`initial_state` instead of ``observe``.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from iocs_agent.geometry import bearing, rotate, unit_vector, wrap_angle
from iocs_agent.kinematics import WheelLimits, saturate_twist

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class Strategy(str, enum.Enum):
    """How the real robot follows the holonomic agent."""

    #: The paper: a virtual holonomic point, reference generator (eq. 21) and unicycle law (eq. 22).
    NCS = 'ncs'
    #: Baseline: near-identity diffeomorphism, the holonomic agent is a point ahead of the robot.
    NID = 'nid'


class Reference(str, enum.Enum):
    """Rotation range of the reference-position generator (eq. 21)."""

    #: The paper's rotation, wrapped to [-pi, pi).
    FAITHFUL = 'faithful'
    #: Rotation clipped to [-pi/2, pi/2]: bounds the loops of targets behind the robot (method F15).
    CLIPPED = 'clipped'
    #: Not the paper's: a target more than pi/2 behind the desired heading is not rotated; the robot
    #: turns in place towards a held target behind it (v = 0, full turn rate), then drives straight.
    TURN_IN_PLACE = 'turn_in_place'


class EstimateInit(str, enum.Enum):
    """Initial position estimate of a follower (the leader always starts at its true position)."""

    OWN_POSITION = 'own_position'
    ZERO = 'zero'


@dataclass(frozen=True)
class Gains:
    """Gains of Table 1 [1/s]: orientation, estimate, holonomic velocity, unicycle speed and turn."""

    k_theta: float = 5.0
    k_p_hat: float = 5.0
    k_p: float = 4.0
    k_v: float = 4.0
    k_omega: float = 25.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _require_positive(f.name, getattr(self, f.name))


@dataclass(frozen=True)
class ControlParams:
    """Parameters of the control law of every agent.

    Attributes:
        dt: control period [s].
        gains: Table 1 gains.
        update_step: lambda, the distance the candidate target must move before the held target is
            updated [m]; the batch simulator may give an array that broadcasts over its rounds.
        iocs: apply the orientation correction; ``False`` runs the HSCL in the body frame (psi = 0).
        strategy: NCS (the paper) or NID (baseline).
        reference: faithful or clipped eq. 21, or turn in place (not the paper's, see :class:`Reference`).
        dead_zone: a held target closer than this gives a zero command [m] (method F9).
        nid_offset: distance of the NID controlled point ahead of the robot centre [m].
        nid_max_speed: optional speed limit of the NID controlled point [m/s].
        wheel_limits: saturate commands at wheel level, keeping the turn radius; ``None``: no limit.
        estimate_init: initial position estimate of the followers.
    """

    dt: float = 0.02
    gains: Gains = field(default_factory=Gains)
    update_step: float | FloatArray = 0.0025
    iocs: bool = True
    strategy: Strategy = Strategy.NCS
    reference: Reference = Reference.FAITHFUL
    dead_zone: float = 2.5e-9
    nid_offset: float = 0.025
    nid_max_speed: float | None = None
    wheel_limits: WheelLimits | None = None
    estimate_init: EstimateInit = EstimateInit.OWN_POSITION

    def __post_init__(self) -> None:
        _require_positive('dt', self.dt)
        _require_positive('update_step', self.update_step, allow_zero=True)
        _require_positive('dead_zone', self.dead_zone, allow_zero=True)
        _require_positive('nid_offset', self.nid_offset)
        if self.nid_max_speed is not None:
            _require_positive('nid_max_speed', self.nid_max_speed)
        # Accept the enums' string values, so that configs can pass plain strings.
        for name, kind in (('strategy', Strategy), ('reference', Reference), ('estimate_init', EstimateInit)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, kind(value))
            except ValueError:
                choices = ', '.join(k.value for k in kind)
                raise ValueError(f'{name} must be one of {choices}, got {value!r}') from None


@dataclass(frozen=True)
class ControllerState:
    """What agent i keeps between ticks (arrays with the caller's leading shape ``S``).

    Attributes:
        position_estimate: p_hat_i, own intermediate point in the common frame (S, 2) [m].
        psi: psi_i = wrap(theta_i - theta_m,i), the true correction angle (S,) [rad].
        intermediate_point: r_i, the virtual holonomic point in the body frame (S, 2) [m] (NCS).
        held_target: s_i, the held virtual desired point in the body frame (S, 2) [m] (NCS).
        pending_turn: Delta theta_m,i of the last step, applied at the next observe (S,) [rad].
        last_pose: own pose of the last tick, world frame (S, 3).
    """

    position_estimate: FloatArray
    psi: FloatArray
    intermediate_point: FloatArray
    held_target: FloatArray
    pending_turn: FloatArray
    last_pose: FloatArray


def _require_positive(name: str, value: float | NDArray[np.float64], allow_zero: bool = False) -> None:
    """``value`` (a number, or an array of per-round values) must be finite and positive."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = np.array(np.nan)
    ok = bool(np.all(np.isfinite(array)) and np.all(array >= 0 if allow_zero else array > 0)) and array.size > 0
    if not ok or isinstance(value, bool):
        what = 'non-negative' if allow_zero else 'positive'
        raise ValueError(f'{name} must be a {what} finite number, got {value!r}')


def controlled_point(params: ControlParams, pose: ArrayLike) -> FloatArray:
    """The point that the formation places (..., 2) [m]: the centre (NCS) or the NID point."""
    pose = np.asarray(pose, dtype=float)
    if params.strategy is Strategy.NID:
        return pose[..., :2] + params.nid_offset * unit_vector(pose[..., 2])
    return pose[..., :2].copy()


def relative_measurements(own_pose: ArrayLike, neighbour_poses: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """What agent i senses of its neighbours, from poses in the world frame.

    Args:
        own_pose: (..., 3) pose of agent i.
        neighbour_poses: (..., K, 3) poses of its neighbours.

    Returns:
        ``(z, eta)``: positions in i's body frame (..., K, 2) [m] and relative headings
        ``wrap(theta_j - theta_i)`` (..., K) [rad].
    """
    own = np.asarray(own_pose, dtype=float)[..., None, :]
    nbr = np.asarray(neighbour_poses, dtype=float)
    z = rotate(-own[..., 2], nbr[..., :2] - own[..., :2])
    eta = wrap_angle(nbr[..., 2] - own[..., 2])
    return z, eta


def initial_state(params: ControlParams, pose: ArrayLike, is_leader: ArrayLike) -> ControllerState:
    """State at the first pose: virtual point on the robot, m-frame on the body frame.

    The leader's intermediate frame is the common frame (psi_0 = theta_0) and its estimate is its true
    position; a follower starts with psi = 0 and the estimate of ``params.estimate_init``.
    """
    pose = np.asarray(pose, dtype=float)
    leader = np.asarray(is_leader, dtype=bool)
    point = controlled_point(params, pose)
    if params.estimate_init is EstimateInit.ZERO:
        point = np.where(leader[..., None], point, 0.0)
    shape = pose.shape[:-1]
    return ControllerState(
        position_estimate=np.broadcast_to(point, shape + (2,)).copy(),
        psi=np.broadcast_to(np.where(leader, wrap_angle(pose[..., 2]), 0.0), shape).copy(),
        intermediate_point=np.zeros(shape + (2,)),
        held_target=np.zeros(shape + (2,)),
        pending_turn=np.zeros(shape),
        last_pose=pose.copy(),
    )


def published_psi(params: ControlParams, state: ControllerState) -> FloatArray:
    """The psi an agent sends its neighbours: the correction it applies (0 without IOCS)."""
    return state.psi if params.iocs else np.zeros_like(state.psi)


def observe(params: ControlParams, state: ControllerState, pose: ArrayLike) -> ControllerState:
    """Take the new own pose of this tick: odometry since the last tick and the new psi.

    Body-frame points are world-fixed, so they are carried into the new body frame by the measured
    rotation and displacement; psi turns with the body and against the intermediate frame.
    """
    pose = np.asarray(pose, dtype=float)
    last = state.last_pose
    turn = wrap_angle(pose[..., 2] - last[..., 2])
    displacement = rotate(-last[..., 2], pose[..., :2] - last[..., :2])

    def carry(point: FloatArray) -> FloatArray:
        return rotate(-turn, point - displacement)

    estimate = state.position_estimate
    if params.strategy is Strategy.NID:
        # Feed-forward of the estimate: the measured motion of the controlled point, in the m-frame.
        moved = rotate(-last[..., 2], controlled_point(params, pose) - controlled_point(params, last))
        estimate = estimate + rotate(published_psi(params, state), moved)
    return ControllerState(
        position_estimate=estimate,
        psi=wrap_angle(state.psi + turn - state.pending_turn),
        intermediate_point=carry(state.intermediate_point),
        held_target=carry(state.held_target),
        pending_turn=np.zeros_like(state.pending_turn),
        last_pose=pose.copy(),
    )


def step(
    params: ControlParams,
    state: ControllerState,
    z: ArrayLike,
    eta: ArrayLike,
    neighbour_estimates: ArrayLike,
    neighbour_psi: ArrayLike,
    neighbour_mask: ArrayLike,
    desired: ArrayLike,
) -> tuple[ControllerState, FloatArray, FloatArray]:
    """One control tick after :func:`observe`: HSCL + IOCS + NCS (or NID).

    Args:
        params: control parameters.
        state: the state returned by ``observe`` (or ``initial_state``) for this tick.
        z: neighbour positions in the body frame (S, K, 2) [m].
        eta: neighbour relative headings (S, K) [rad].
        neighbour_estimates: the neighbours' p_hat_j of this tick (S, K, 2) [m].
        neighbour_psi: the neighbours' published psi_j of this tick (S, K) [rad].
        neighbour_mask: which of the K slots are real neighbours (S, K); padding slots are ignored.
        desired: p*_i, own desired position in the common frame (S, 2) [m].

    Returns:
        ``(state, v, omega)``: the state to keep and the command for this tick [m/s], [rad/s].
    """
    gains = params.gains
    dt = params.dt
    mask = np.asarray(neighbour_mask, dtype=bool)
    z = np.asarray(z, dtype=float)
    eta = np.asarray(eta, dtype=float)
    psi = state.psi
    psi_used = published_psi(params, state)
    estimate = state.position_estimate

    if params.strategy is Strategy.NID:
        offset = params.nid_offset
        # Body-frame z_j - z_i from the measurements (z_ij and eta_ij).
        relative = z + offset * (unit_vector(eta) - np.array([1.0, 0.0]))
    else:
        relative = z - state.intermediate_point[..., None, :]
    seen = rotate(psi_used[..., None], relative)  # y_ij: neighbour seen from the virtual agent, m-frame

    velocity = gains.k_p * (np.asarray(desired, dtype=float) - estimate)  # u_i, m-frame
    estimates_j = np.asarray(neighbour_estimates, dtype=float)
    disagreement = np.where(mask[..., None], estimates_j - estimate[..., None, :] - seen, 0.0)
    consensus = gains.k_p_hat * disagreement.sum(axis=-2)
    # sin of the whole per-edge angle theta_m,j - theta_m,i: no antipodal trap (method F17).
    edge_angle = eta - np.asarray(neighbour_psi, dtype=float) + psi_used[..., None]
    turn = dt * gains.k_theta * np.where(mask, np.sin(edge_angle), 0.0).sum(axis=-1)

    if params.strategy is Strategy.NID:
        command = rotate(-psi_used, velocity)
        if params.nid_max_speed is not None:
            norm = np.linalg.norm(command, axis=-1, keepdims=True)
            command = command * np.minimum(1.0, params.nid_max_speed / np.maximum(norm, 1e-300))
        v, omega = command[..., 0], command[..., 1] / params.nid_offset
        new_state = dataclasses.replace(state, position_estimate=estimate + dt * consensus, pending_turn=turn)
    else:
        target = state.intermediate_point
        rotation = wrap_angle(bearing(target) + psi)  # beta_i - theta*_i, theta*_i = theta_m,i
        if params.reference is Reference.CLIPPED:
            rotation = np.clip(rotation, -0.5 * np.pi, 0.5 * np.pi)
        elif params.reference is Reference.TURN_IN_PLACE:
            # Behind the desired heading eq. 21 would send the robot round a loop: aim at the target itself.
            rotation = np.where(np.abs(rotation) > 0.5 * np.pi, 0.0, rotation)
        candidate = rotate(rotation, target)
        moved = np.linalg.norm(candidate - state.held_target, axis=-1) > params.update_step
        held = np.where(moved[..., None], candidate, state.held_target)
        distance = np.linalg.norm(held, axis=-1)
        heading_error = bearing(held)
        parked = distance <= params.dead_zone
        v = np.where(parked, 0.0, gains.k_v * distance * np.cos(heading_error))
        omega = np.where(parked, 0.0, gains.k_omega * np.sin(heading_error))
        if params.reference is Reference.TURN_IN_PLACE:
            # A unicycle can turn on the spot: a held target behind the robot is faced first, at the full
            # turn rate (continuous with eq. 22 at +-pi/2), instead of reversing in an arc.
            behind = ~parked & (np.cos(heading_error) < 0.0)
            v = np.where(behind, 0.0, v)
            omega = np.where(behind, np.where(np.sin(heading_error) >= 0.0, gains.k_omega, -gains.k_omega), omega)
        new_state = dataclasses.replace(
            state,
            position_estimate=estimate + dt * (consensus + velocity),
            intermediate_point=target + dt * rotate(-psi_used, velocity),
            held_target=held,
            pending_turn=turn,
        )
    if params.wheel_limits is not None:
        v, omega = saturate_twist(v, omega, params.wheel_limits)
    return new_state, np.asarray(v, dtype=float), np.asarray(omega, dtype=float)

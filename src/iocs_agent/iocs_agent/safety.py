"""The safety stage after the NCS: the smallest change of (v, omega) that keeps bodies apart and inside the arena.

Pure numpy, no ROS; every function broadcasts over leading axes ``S`` like :mod:`iocs_agent.law` (one
agent in its node: ``S = ()``; the batch simulator: ``S = (rounds, N)``). The method, its guarantees
and the choice of parameters are in ``docs/safety.md``; in short:

* Control barrier functions on the *controlled point* ``p = c + l e(theta)``, ``l`` ahead of the
  wheel axle. In the body frame (x forward, y left) its velocity is ``u = (v, l omega)``, so every
  barrier condition is a half-plane in ``u`` and the command can be steered, not only braked.
* Another robot that runs the stage too (``shared``): ``h = |p_i - p_j| - D``, ``D = 2 (r + l) +
  margin`` (the disc of radius ``r + l`` around ``p`` holds the body); each robot takes half:
  ``dh_i/dt >= -gain h / 2``. An obstacle that may not cooperate (an IR point): a point of radius
  ``obstacle_radius``, full share.
* Arena walls from the scenario, full share, on the robot centre (exact for the body, limits ``v``
  only) or on the controlled point (can steer; conservative by up to ``2 l``).
* One QP per robot in its two variables: ``min |u - u_nominal|^2`` over the half-planes, solved
  exactly by enumerating the unconstrained optimum, the projections onto each line and the corners
  of each pair (the optimum of a 2-D QP is one of them), vectorised.
* Liveness, with state (:class:`EscapeState`): a robot that the stage has held nearly still against
  a nominal command for ``escape_after`` seconds *escapes*: for ``escape_for`` seconds its target is
  no longer the nominal but a slide along the tangent of its closest constraint at ``escape_speed``
  (first to the right, then alternating), still filtered by the same conditions, while the nominal
  is not arriving. Continuous tie-breaking alone cannot do this: every continuous rule has nominals
  that it cuts to zero.
* No feasible command: brake (``v = omega = 0``). A solution faster than the nominal (only possible
  inside an unsafe set) is scaled down to the nominal speed (not an escaping robot's: its target is
  ``escape_speed`` long, and inside an unsafe set the conditions set the speed). Finally the
  wheel limits: scaling a twist by ``s`` in [0, 1] keeps every condition ``a.u <= b`` with ``b >= 0``
  (``a.(s u) <= max(0, a.u)``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from iocs_agent.kinematics import WheelLimits, saturate_twist

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

MAX_ESCAPE_SECONDS = 3600.0  # escape_after and escape_for beyond an hour are a unit mistake
_FEASIBLE_TOL = 1e-12  # m/s: a candidate counts as satisfying a condition up to this much
_PARALLEL_TOL = 1e-9  # |sin| between two condition normals below which they have no corner


class SafetyKind(str, enum.Enum):
    """Whether the safety stage runs."""

    #: No stage: the command of the NCS goes to the wheels as it is (the paper).
    NONE = 'none'
    #: Control barrier functions on the controlled point, one small QP per robot.
    BARRIER = 'barrier'


class WallMode(str, enum.Enum):
    """How the arena's edges enter the stage."""

    #: Not at all (the arena is not known, or walls are physical).
    OFF = 'off'
    #: On the robot centre: exact for the body, only ``v`` is limited.
    CENTRE = 'centre'
    #: On the controlled point: the robot can steer away, conservative by up to ``2 l``.
    POINT = 'point'


@dataclass(frozen=True)
class SafetyParams:
    """Parameters of the safety stage (SI). Field names are the scenario's ``safety:`` keys.

    Attributes:
        kind: ``none`` (identity) or ``barrier``.
        body_radius: radius of every robot's body [m] (the e-puck's is 0.037).
        margin: gap kept between two bodies, and between a body and an obstacle point, beyond
            touching [m]; it absorbs the discrete time step and sensing latency.
        wall_margin: gap kept between a body and the arena's edge [m].
        sensing_radius: robots whose centres are farther than this are not sensed [m].
        gain: barrier gain [1/s]: a robot may approach a constraint at most ``gain`` times its
            distance to it (shared: half of it each).
        projection_distance: ``l``, distance of the controlled point ahead of the axle [m].
        walls: ``off``, ``centre`` or ``point`` (see :class:`WallMode`).
        right_hand_bias: tie-breaking in [0, 1]: this fraction of the speed that a robot
            condition removes from the nominal is given back to the right of the obstacle, so that
            two robots facing each other pass left side to left side (0: off).
        obstacle_radius: radius given to an obstacle point that does not run the stage (an IR
            reading: a point of the obstacle's surface) [m].
        escape_after: a robot held nearly still against its nominal command this long escapes [s]
            (0: never; needs an :class:`EscapeState`).
        escape_for: how long an escape lasts [s].
        escape_speed: speed of the controlled point along the tangent during an escape [m/s].
    """

    kind: SafetyKind = SafetyKind.NONE
    body_radius: float = 0.037
    margin: float = 0.005
    wall_margin: float = 0.005
    sensing_radius: float = 0.3
    gain: float = 5.0
    projection_distance: float = 0.01
    walls: WallMode = WallMode.POINT
    right_hand_bias: float = 1.0
    obstacle_radius: float = 0.0
    escape_after: float = 1.0
    escape_for: float = 1.5
    escape_speed: float = 0.03

    def __post_init__(self) -> None:
        for name, kind in (('kind', SafetyKind), ('walls', WallMode)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, kind(value))
            except ValueError:
                choices = ', '.join(k.value for k in kind)
                raise ValueError(f'{name} must be one of {choices}, got {value!r}') from None
        for name, positive in (('body_radius', False), ('margin', False), ('wall_margin', False),
                               ('sensing_radius', True), ('gain', True), ('projection_distance', True),
                               ('right_hand_bias', False), ('obstacle_radius', False), ('escape_after', False),
                               ('escape_for', True), ('escape_speed', True)):
            _require_number(name, getattr(self, name), positive)
        for name in ('escape_after', 'escape_for'):
            if getattr(self, name) > MAX_ESCAPE_SECONDS:
                raise ValueError(f'{name} must be at most {MAX_ESCAPE_SECONDS:g} s, got {getattr(self, name)!r}')
        if self.right_hand_bias > 1.0:
            raise ValueError(f'right_hand_bias must be at most 1, got {self.right_hand_bias!r}')
        if self.sensing_radius <= self.safe_distance + 2.0 * self.projection_distance:
            raise ValueError(
                f'sensing_radius ({self.sensing_radius} m) must exceed 2 (body_radius + 2 projection_distance) + '
                f'margin = {self.safe_distance + 2.0 * self.projection_distance:.4g} m, so that a robot is sensed '
                'before its controlled point can be closer than the safe distance')

    @property
    def safe_distance(self) -> float:
        """Distance [m] kept between the controlled points of two robots that both run the stage."""
        return 2.0 * (self.body_radius + self.projection_distance) + self.margin


    def escape_steps(self, dt: float) -> tuple[int, int]:
        """``(escape_after, escape_for)`` in control steps of ``dt`` [s] (escape_after 0: never)."""
        after = 0 if self.escape_after == 0 else max(1, int(np.ceil(self.escape_after / dt - 1e-9)))
        return after, max(1, int(np.ceil(self.escape_for / dt - 1e-9)))


#: The stage holds a robot *nearly still* when its controlled point moves at most this fraction of
#: the nominal's speed.
ESCAPE_STILL = 0.1
#: Nominals slower than this [m/s] (at the controlled point) never count as held: the robot is arriving.
ESCAPE_MIN_NOMINAL = 0.002


@dataclass(frozen=True)
class EscapeState:
    """The stage's memory per robot (leading shape ``S``): how long it has been held, and its escape.

    Attributes:
        held: consecutive steps in which the stage held the robot nearly still against its nominal.
        left: steps of the current escape still to go (0: not escaping).
        side: +1: the current (or next) escape slides to the right of the closest constraint, -1: left.
    """

    held: IntArray
    left: IntArray
    side: FloatArray

    @classmethod
    def start(cls, shape: tuple[int, ...] = ()) -> EscapeState:
        """Nobody held, nobody escaping, the first escape to the right."""
        return cls(np.zeros(shape, dtype=np.int64), np.zeros(shape, dtype=np.int64), np.ones(shape))

    def take(self, keep: IntArray) -> EscapeState:
        """The robots of rows ``keep`` of the first axis (the batch retiring finished rounds)."""
        return EscapeState(self.held[keep], self.left[keep], self.side[keep])

    def begun(self, before: EscapeState) -> BoolArray:
        """Robots whose escape began in the step from ``before`` to this memory."""
        return (self.left > 0) & (before.left == 0)

    def forgotten(self) -> EscapeState:
        """Nothing counted and no escape under way, the side of the next escape kept (a robot stopped
        without the stage: what it counted belongs to a situation that has passed)."""
        return EscapeState(np.zeros_like(self.held), np.zeros_like(self.left), self.side)


def _require_number(name: str, value: object, positive: bool) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
    ok = ok and (value > 0 if positive else value >= 0)
    if not ok:
        raise ValueError(f'{name} must be a {"positive" if positive else "non-negative"} finite number, got {value!r}')


@dataclass(frozen=True)
class SafetyInfo:
    """What the stage did, per robot (leading shape ``S``), for logs and records.

    Attributes:
        active: number of conditions that hold with equality at the chosen command.
        braked: no command satisfies every condition (inside an unsafe set): braked to zero.
        modified: the command differs from the nominal one.
        robot_barrier: smallest ``h`` over sensed robots and obstacle points [m] (inf if none).
        wall_barrier: smallest ``h`` over the arena's edges [m] (inf if walls are off).
        escaping: the robot is escaping in this step.
        escape: the memory for the next step (None when none was given).
    """

    active: IntArray
    braked: BoolArray
    modified: BoolArray
    robot_barrier: FloatArray
    wall_barrier: FloatArray
    escaping: BoolArray
    escape: EscapeState | None = None


class Arena(Protocol):
    """The field ``[0, width] x [0, height]`` [m] of the world frame, e.g. :class:`iocs_agent.scenario.Arena`."""

    @property
    def width(self) -> float: ...

    @property
    def height(self) -> float: ...


def in_sensing_range(points: ArrayLike, sensing_radius: float) -> BoolArray:
    """Whether body-frame points (..., 2) [m] are finite and within ``sensing_radius`` [m] of the centre.

    The one range test of the pose sources' nearby topics and of :func:`safe_command`, so both agree
    to the last bit.
    """
    points = np.asarray(points, dtype=float)
    with np.errstate(invalid='ignore'):
        distance = np.hypot(points[..., 0], points[..., 1])
        return np.isfinite(distance) & (distance <= sensing_radius)


def safe_command(
    params: SafetyParams,
    limits: WheelLimits | None,
    pose: ArrayLike,
    v: ArrayLike,
    omega: ArrayLike,
    obstacles: ArrayLike,
    obstacle_mask: ArrayLike,
    obstacle_shared: ArrayLike,
    arena: Arena | None,
    escape: EscapeState | None = None,
    dt: float | None = None,
) -> tuple[FloatArray, FloatArray, SafetyInfo]:
    """The command closest to ``(v, omega)`` that keeps the robot's body safe; apply after the NCS.

    Args:
        params: the stage's parameters (``kind == 'none'`` returns the command unchanged).
        limits: wheel limits applied again after the filter; None: none.
        pose: own pose in the world frame (S, 3) [m, m, rad] (for the arena's edges).
        v: nominal forward speed (S,) [m/s].
        omega: nominal turn rate (S,) [rad/s].
        obstacles: sensed things in the own body frame (S, M, 3): ``x, y`` [m] of another robot's
            centre or of an obstacle point, and the other robot's heading relative to ours [rad]
            (used for shared entries only).
        obstacle_mask: which of the M slots hold something (S, M); others are ignored, even NaN.
        obstacle_shared: the thing is a robot that runs this stage too (S, M): it takes half of the
            pairwise condition; otherwise a point of ``obstacle_radius`` that we avoid alone.
        arena: the field, world frame; None: no walls.
        escape: the memory of the last step (:meth:`EscapeState.start` at first); None: no escapes.
        dt: the control step [s], required with ``escape``.

    Returns:
        ``(v, omega, info)``: the safe command [m/s], [rad/s] (S,) and :class:`SafetyInfo`, whose
        ``escape`` is the memory to pass to the next step.
    """
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    shape = np.broadcast_shapes(v.shape, omega.shape)
    if params.kind is SafetyKind.NONE:
        inf = np.full(shape, np.inf)
        info = SafetyInfo(active=np.zeros(shape, dtype=np.int64), braked=np.zeros(shape, dtype=bool),
                          modified=np.zeros(shape, dtype=bool), robot_barrier=inf, wall_barrier=inf.copy(),
                          escaping=np.zeros(shape, dtype=bool), escape=escape)
        return v, omega, info
    if escape is not None and dt is None:
        raise ValueError('safe_command needs dt with an escape state')
    v = np.broadcast_to(v, shape)
    omega = np.broadcast_to(omega, shape)
    ell = params.projection_distance
    # The nominal velocity of the controlled point in the body frame.
    nx, ny = v, ell * omega
    rx, ry, rb, r_valid, r_barrier = _robot_conditions(params, obstacles, obstacle_mask, obstacle_shared, shape)
    wx, wy, wb, w_valid, w_barrier = _wall_conditions(params, np.asarray(pose, dtype=float), arena, shape)
    ax = np.concatenate((rx, wx), axis=-1)
    ay = np.concatenate((ry, wy), axis=-1)
    bound = np.concatenate((rb, wb), axis=-1)
    valid = np.concatenate((r_valid, w_valid), axis=-1)

    tx, ty = nx, ny
    if params.right_hand_bias > 0 and rx.shape[-1] > 0:
        # The speed a robot condition cuts off the nominal is partly given back along the condition's
        # line, to the right of the direction towards the obstacle.
        cut = np.where(r_valid, np.maximum(rx * nx[..., None] + ry * ny[..., None] - rb, 0.0), 0.0)
        tx = nx + params.right_hand_bias * np.sum(cut * ry, axis=-1)
        ty = ny - params.right_hand_bias * np.sum(cut * rx, axis=-1)
    nominal_speed = np.hypot(nx, ny)
    cap = nominal_speed
    escaping = np.zeros(shape, dtype=bool)
    if escape is not None and params.escape_after > 0:
        escaping = (np.broadcast_to(escape.left > 0, shape) & np.any(valid, axis=-1)
                    & (nominal_speed >= ESCAPE_MIN_NOMINAL))
        if np.any(escaping):
            barrier = np.concatenate((r_barrier, w_barrier), axis=-1)
            tx, ty = _escape_target(params, escape, tx, ty, ax, ay, barrier, valid, escaping)
            # Not capped: outside every unsafe set the optimum is no longer than the target
            # (escape_speed) anyway; inside one, it is the speed the conditions demand.
            cap = np.where(escaping, np.inf, nominal_speed)

    ux, uy, feasible, changed = _project(tx, ty, ax, ay, bound, valid)
    ux = np.where(feasible, ux, 0.0)  # brake
    uy = np.where(feasible, uy, 0.0)
    speed = np.hypot(ux, uy)
    slower = np.where(speed > cap, cap / np.maximum(speed, 1e-300), 1.0)
    changed = changed | (tx != nx) | (ty != ny)
    # Where nothing had to change, the nominal command itself (not its round trip through u).
    v_safe = np.where(changed, ux * slower, v)
    omega_safe = np.where(changed, uy * slower / ell, omega)
    if limits is not None:
        v_safe, omega_safe = saturate_twist(v_safe, omega_safe, limits)
    v_safe = np.asarray(v_safe, dtype=float)
    omega_safe = np.asarray(omega_safe, dtype=float)
    usable = valid & (ax * ax + ay * ay > 0)
    residual = ax * v_safe[..., None] + ay * (ell * omega_safe)[..., None] - bound
    info = SafetyInfo(
        active=np.sum(usable & (np.abs(residual) <= _tolerance(bound)), axis=-1),
        braked=~feasible,
        modified=(v_safe != v) | (omega_safe != omega),
        robot_barrier=np.min(np.where(r_valid, r_barrier, np.inf), axis=-1, initial=np.inf),
        wall_barrier=np.min(np.where(w_valid, w_barrier, np.inf), axis=-1, initial=np.inf),
        escaping=escaping,
        escape=None if escape is None else _remember(params, escape, dt, shape, escaping, feasible, nominal_speed,
                                                     speed * slower),
    )
    return v_safe, omega_safe, info


def _escape_target(params: SafetyParams, escape: EscapeState, tx: FloatArray, ty: FloatArray, ax: FloatArray,
                   ay: FloatArray, barrier: FloatArray, valid: BoolArray,
                   escaping: BoolArray) -> tuple[FloatArray, FloatArray]:
    """The target of escaping robots (S,): ``escape_speed`` along the tangent of the closest condition
    (smallest ``h``; measured against the condition the nominal breaks most: as many converged in
    the N = 6 table with the clipped eq. 21, fewer deadlocks, docs/safety.md)."""
    ax, ay = np.broadcast_to(ax, barrier.shape), np.broadcast_to(ay, barrier.shape)
    usable = valid & (np.hypot(ax, ay) > 1e-12)
    closest = np.argmin(np.where(usable, barrier, np.inf), axis=-1)[..., None]
    cx = np.take_along_axis(ax, closest, axis=-1)[..., 0]
    cy = np.take_along_axis(ay, closest, axis=-1)[..., 0]
    norm = np.maximum(np.hypot(cx, cy), 1e-300)
    # (cx, cy) points into the constraint; (cy, -cx) is its right-hand tangent.
    side = np.broadcast_to(escape.side, escaping.shape)
    ex = params.escape_speed * side * cy / norm
    ey = -params.escape_speed * side * cx / norm
    return np.where(escaping, ex, tx), np.where(escaping, ey, ty)


def _remember(params: SafetyParams, escape: EscapeState, dt: float | None, shape: tuple[int, ...],
              escaping: BoolArray, feasible: BoolArray, nominal_speed: FloatArray, speed: FloatArray) -> EscapeState:
    """The memory after this step: count the steps held nearly still, start, run and end escapes.

    Held: a feasible command (a braked robot is not held: no command would be safe), a nominal of
    at least ``ESCAPE_MIN_NOMINAL``, and at most ``ESCAPE_STILL`` of its speed left. An escape ends
    after its steps, or at once when the robot may not escape in a step (arrived, nothing sensed);
    each end turns the side of the next one.
    """
    assert dt is not None
    after, duration = params.escape_steps(dt)
    left = np.broadcast_to(escape.left, shape)
    side = np.broadcast_to(escape.side, shape)
    held_now = (~escaping & feasible & (nominal_speed >= ESCAPE_MIN_NOMINAL)
                & (speed <= ESCAPE_STILL * nominal_speed) & (left == 0))
    held = np.where(held_now, np.broadcast_to(escape.held, shape) + 1, 0)
    begin = held_now & (held >= after) & (after > 0)
    ending = (left > 0) & (~escaping | (left == 1))
    return EscapeState(held=np.where(begin, 0, held).astype(np.int64),
                       left=np.where(begin, duration, np.where(escaping, left - 1, 0)).astype(np.int64),
                       side=np.where(ending, -side, side).astype(float))


def _tolerance(bound: FloatArray) -> FloatArray:
    return _FEASIBLE_TOL * (1.0 + np.abs(bound))


Conditions = tuple[FloatArray, FloatArray, FloatArray, BoolArray, FloatArray]


def _robot_conditions(params: SafetyParams, obstacles: ArrayLike, mask: ArrayLike, shared: ArrayLike,
                      shape: tuple[int, ...]) -> Conditions:
    """Half-planes ``ax u_x + ay u_y <= bound`` (S, M) of the sensed robots and obstacle points, and h [m]."""
    obstacles = np.asarray(obstacles, dtype=float)
    if obstacles.ndim < 2 or obstacles.shape[-1] != 3:
        raise ValueError(f'obstacles must be (..., M, 3) (x, y, relative heading), got {obstacles.shape}')
    m = obstacles.shape[-2]
    obstacles = np.broadcast_to(obstacles, shape + (m, 3))
    mask = np.broadcast_to(np.asarray(mask, dtype=bool), shape + (m,))
    shared = np.broadcast_to(np.asarray(shared, dtype=bool), shape + (m,))
    ell = params.projection_distance
    heading = obstacles[..., 2]
    with np.errstate(invalid='ignore'):
        valid = mask & in_sensing_range(obstacles[..., :2], params.sensing_radius) & (np.isfinite(heading) | ~shared)
    # Our controlled point is (l, 0); the other's is its centre plus l along its heading (shared), or the
    # obstacle point itself. Unused slots get a harmless far point.
    x = np.where(valid, obstacles[..., 0], -1.0)
    y = np.where(valid, obstacles[..., 1], 0.0)
    turn = np.where(valid & shared, heading, 0.0)
    away_x = ell - np.where(shared, x + ell * np.cos(turn), x)
    away_y = -np.where(shared, y + ell * np.sin(turn), y)
    distance = np.hypot(away_x, away_y)
    apart = distance > 1e-12
    # Coincident points: push straight back (any direction would do; this one is reproducible).
    safe_distance = np.where(apart, distance, 1.0)
    away_x = np.where(apart, away_x / safe_distance, -1.0)
    away_y = np.where(apart, away_y / safe_distance, 0.0)
    keep = np.where(shared, params.safe_distance, params.body_radius + ell + params.obstacle_radius + params.margin)
    barrier = distance - keep
    share = np.where(shared, 0.5, 1.0)
    # dh/dt = away . u >= -share gain h   <=>   -away . u <= share gain h
    return -away_x, -away_y, share * params.gain * barrier, valid, barrier


def _wall_conditions(params: SafetyParams, pose: FloatArray, arena: Arena | None,
                     shape: tuple[int, ...]) -> Conditions:
    """Half-planes of the arena's left, right, bottom and top edges (S, 4), and h [m]."""
    if params.walls is WallMode.OFF or arena is None:
        empty = np.zeros(shape + (0,))
        return empty, empty, empty, np.zeros(shape + (0,), dtype=bool), empty
    pose = np.broadcast_to(pose, shape + (3,))
    cos, sin = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    ell = params.projection_distance
    if params.walls is WallMode.POINT:
        x, y = pose[..., 0] + ell * cos, pose[..., 1] + ell * sin
        keep = params.body_radius + ell + params.wall_margin
    else:
        x, y = pose[..., 0], pose[..., 1]
        keep = params.body_radius + params.wall_margin
    barrier = np.stack((x - keep, arena.width - keep - x, y - keep, arena.height - keep - y), axis=-1)
    # Inward normals n of the edges in the body frame, R(-theta) n; the condition is -n . u <= gain h.
    inward_x = np.array([1.0, -1.0, 0.0, 0.0])
    inward_y = np.array([0.0, 0.0, 1.0, -1.0])
    body_x = cos[..., None] * inward_x + sin[..., None] * inward_y
    body_y = cos[..., None] * inward_y - sin[..., None] * inward_x
    if params.walls is WallMode.CENTRE:
        body_y = np.zeros_like(body_y)  # the centre moves along the body's x only
    return -body_x, -body_y, params.gain * barrier, np.ones(shape + (4,), dtype=bool), barrier


def _project(tx: FloatArray, ty: FloatArray, ax: FloatArray, ay: FloatArray, bound: FloatArray,
             valid: BoolArray) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
    """The point closest to ``(tx, ty)`` (S,) in ``{u : ax_k u_x + ay_k u_y <= bound_k, valid k}`` (S, K).

    Exact, in closed form (docs/safety.md): the optimum of a 2-D QP is the target itself, its
    projection onto one line or the corner of two. (1) If the projection onto a line that the
    target breaks satisfies every condition, it is the optimum (no point of the set is closer than
    that line). (2) Otherwise the optimum is the feasible corner closest to the target, of two lines
    at least one of which the target breaks. Only robots whose target breaks a condition are
    solved; for a robot whose every bound is >= 0 (0 is feasible), a condition with ``bound >= |a|
    |target|`` is left out: the optimum is no longer than the target, so it satisfies it anyway.

    Returns:
        ``(ux, uy, feasible, changed)``; ``changed`` where the target broke a condition.
    """
    shape = np.broadcast_shapes(tx.shape, ty.shape, bound.shape[:-1])
    k_all = bound.shape[-1]
    count = int(np.prod(shape, dtype=np.int64))
    tx = np.broadcast_to(tx, shape).reshape(count)
    ty = np.broadcast_to(ty, shape).reshape(count)
    ax, ay, bound, valid = (np.broadcast_to(a, shape + (k_all,)).reshape(count, k_all) for a in (ax, ay, bound, valid))
    norm = np.hypot(ax, ay)
    usable = valid & (norm > 1e-12)
    tolerance = _tolerance(bound)
    excess = ax * tx[:, None] + ay * ty[:, None] - bound
    violated = usable & (excess > tolerance)
    broken = np.any(violated, axis=-1)
    ux, uy = tx.copy(), ty.copy()
    feasible = np.ones(count, dtype=bool)
    if not np.any(broken):
        return ux.reshape(shape), uy.reshape(shape), feasible.reshape(shape), broken.reshape(shape)
    pick = np.flatnonzero(broken)
    sx, sy = tx[pick], ty[pick]
    use = usable[pick]
    b = bound[pick]
    inside = np.all(~use | (b >= 0), axis=-1)
    may_bind = use & ~(inside[:, None] & (b >= norm[pick] * np.hypot(sx, sy)[:, None] + tolerance[pick]))
    k = int(np.max(np.sum(may_bind, axis=-1)))
    order = np.argsort(~may_bind, axis=-1, kind='stable')[:, :k]
    use = np.take_along_axis(may_bind, order, axis=-1)
    s_ax = np.where(use, np.take_along_axis(ax[pick], order, axis=-1), 0.0)
    s_ay = np.where(use, np.take_along_axis(ay[pick], order, axis=-1), 0.0)
    s_b = np.where(use, np.take_along_axis(b, order, axis=-1), 0.0)
    s_tol = np.take_along_axis(tolerance[pick], order, axis=-1)[:, None, :]
    s_excess = np.take_along_axis(excess[pick], order, axis=-1)
    s_violated = np.take_along_axis(violated[pick], order, axis=-1)
    n2 = np.where(use, s_ax * s_ax + s_ay * s_ay, 1.0)

    def satisfies(cx: FloatArray, cy: FloatArray, rows: slice | IntArray) -> BoolArray:
        slack = cx[..., None] * s_ax[rows, None, :] + cy[..., None] * s_ay[rows, None, :] - s_b[rows, None, :]
        return np.all((slack <= s_tol[rows]) | ~use[rows, None, :], axis=-1)

    # (1) Projections onto the broken lines.
    step = s_excess / n2
    px = sx[:, None] - step * s_ax
    py = sy[:, None] - step * s_ay
    ok = s_violated & satisfies(px, py, slice(None))
    best = np.argmin(np.where(ok, step * step * n2, np.inf), axis=-1)
    rows = np.arange(len(pick))
    found = ok[rows, best]
    ux[pick[found]] = px[found, best[found]]
    uy[pick[found]] = py[found, best[found]]
    rest = np.flatnonzero(~found)
    if not len(rest):
        return ux.reshape(shape), uy.reshape(shape), feasible.reshape(shape), broken.reshape(shape)
    # (2) Corners of two lines, one of them broken.
    first, second = np.triu_indices(k, 1)
    a1x, a1y, b1 = s_ax[rest][:, first], s_ay[rest][:, first], s_b[rest][:, first]
    a2x, a2y, b2 = s_ax[rest][:, second], s_ay[rest][:, second], s_b[rest][:, second]
    det = a1x * a2y - a1y * a2x
    n2r = n2[rest]
    crossing = (use[rest][:, first] & use[rest][:, second] & (s_violated[rest][:, first] | s_violated[rest][:, second])
                & (np.abs(det) > _PARALLEL_TOL * np.sqrt(n2r[:, first] * n2r[:, second])))
    det = np.where(crossing, det, 1.0)
    cx = (a2y * b1 - a1y * b2) / det
    cy = (a1x * b2 - a2x * b1) / det
    ok = crossing & satisfies(cx, cy, rest)
    cost = np.where(ok, (cx - sx[rest, None]) ** 2 + (cy - sy[rest, None]) ** 2, np.inf)
    best = np.argmin(cost, axis=-1)
    corner_rows = np.arange(len(rest))
    chosen = pick[rest]
    ux[chosen] = cx[corner_rows, best]
    uy[chosen] = cy[corner_rows, best]
    feasible[chosen] = ok[corner_rows, best]
    return ux.reshape(shape), uy.reshape(shape), feasible.reshape(shape), broken.reshape(shape)

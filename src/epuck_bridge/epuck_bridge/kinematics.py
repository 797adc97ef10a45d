"""Twists <-> e-puck wheel steps, in SI, on top of :mod:`iocs_agent.kinematics`.

One step is ``pi * wheel_diameter / steps_per_revolution`` metres of wheel travel: 0.1288 mm for
the 41 mm wheel, 7764 steps per metre, so 0.1 m/s is 776 steps/s (the widely copied ROS driver
mixed metres and centimetres and sent 25).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from iocs_agent.kinematics import WheelLimits, integrate_unicycle, saturate_twist, twist_to_wheels, wheels_to_twist

#: The firmware's wheel-rate clamp [steps/s] per robot generation (docs/epuck_bridge.md).
MAX_STEPS_PER_SECOND = {'epuck1': 1000, 'epuck2': 1100}
GENERATIONS = tuple(MAX_STEPS_PER_SECOND)


def max_steps_per_second(generation: str) -> int:
    """The wheel-rate limit [steps/s] of ``epuck1`` (1000) or ``epuck2`` (1100)."""
    try:
        return MAX_STEPS_PER_SECOND[generation]
    except (KeyError, TypeError):
        raise ValueError(f'generation must be one of {", ".join(GENERATIONS)}, got {generation!r}') from None


@dataclass(frozen=True)
class EpuckGeometry:
    """Wheels and motor limit of one robot generation (SI; config/robots/epuck.yaml).

    Attributes:
        wheel_diameter: [m], about 0.041.
        axle_length: distance between the wheels [m], about 0.053.
        steps_per_revolution: motor steps per wheel turn, 1000.
        max_steps_per_second: firmware clamp: e-puck1 1000, e-puck2 1100.
    """

    wheel_diameter: float = 0.041
    axle_length: float = 0.053
    steps_per_revolution: int = 1000
    max_steps_per_second: int = 1000

    def __post_init__(self) -> None:
        for name in ('wheel_diameter', 'axle_length', 'steps_per_revolution', 'max_steps_per_second'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive number, got {value!r}')

    @property
    def steps_per_metre(self) -> float:
        return self.steps_per_revolution / (math.pi * self.wheel_diameter)

    @classmethod
    def of(cls, generation: str, **dimensions: float) -> EpuckGeometry:
        """The geometry of a generation (its speed limit), with the given dimensions [m]."""
        return cls(**dimensions, max_steps_per_second=max_steps_per_second(generation))

    @property
    def limits(self) -> WheelLimits:
        return WheelLimits(self.axle_length, self.max_steps_per_second / self.steps_per_metre)


def twist_to_steps(v: float, omega: float, geometry: EpuckGeometry) -> tuple[int, int]:
    """Left and right wheel rates [steps/s] for a twist [m/s, rad/s], saturated keeping the turn radius."""
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f'twist must be finite, got v={v}, omega={omega}')
    v, omega = saturate_twist(v, omega, geometry.limits)
    left, right = twist_to_wheels(v, omega, geometry.axle_length)
    limit = geometry.max_steps_per_second

    def steps(speed: float) -> int:
        return int(max(-limit, min(limit, round(float(speed) * geometry.steps_per_metre))))
    return steps(left), steps(right)


def steps_to_twist(left: float, right: float, geometry: EpuckGeometry) -> tuple[float, float]:
    """Twist [m/s, rad/s] of wheel rates [steps/s]."""
    v, omega = wheels_to_twist(left / geometry.steps_per_metre, right / geometry.steps_per_metre,
                               geometry.axle_length)
    return float(v), float(omega)


def odometry(pose: np.ndarray, left_steps: float, right_steps: float, geometry: EpuckGeometry) -> np.ndarray:
    """Pose after the wheels turned by these steps (arc of constant curvature), world frame."""
    v, omega = steps_to_twist(left_steps, right_steps, geometry)
    return integrate_unicycle(pose, v, omega, 1.0)

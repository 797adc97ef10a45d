"""The e-puck's eight IR proximity sensors: readings to obstacle points in the body frame, and back.

Pure (numpy only). Body frame: x forward, y left, metres, origin at the robot centre (REP 103).

Where the numbers come from (docs/epuck_bridge.md, "Proximity"): the sensor layout and the table of
reading against distance are those of the e-puck driver published by Cyberbotics (epuck_ros2,
measured on e-puck2 hardware; e-puck1 has the same sensors and layout): sensors ps0..ps7 sit on a
circle of 35 mm around the centre and look outwards at -15, -45, -90, -150, 150, 90, 45, 15 degrees
(ps0 front right, ps7 front left). The advanced sercom proximity command returns the firmware's
*calibrated* values (reflected IR minus ambient light minus the offset of the last calibration), so
that nothing in front reads about 0 and contact about 4095.

Limits: reflected IR depends on the obstacle's colour, material and angle and on ambient light (a
black or shiny body may not be seen at all, a white wall is seen further); the table is one
calibration of one robot; beyond about 4 cm a reading is lost in noise. Treat these points as a last
line of defence against touching, never as the robot's primary sensing. The emulator's inverse
(:func:`readings_from_discs`) uses one ray per sensor, while a real sensor sees a cone.
"""

from __future__ import annotations

import math

import numpy as np

NUM_SENSORS = 8
#: Direction of each sensor ps0..ps7 in the body frame [rad] (0 forward, positive to the left).
SENSOR_ANGLES = np.radians([-15.0, -45.0, -90.0, -150.0, 150.0, 90.0, 45.0, 15.0])
#: Distance of each sensor from the robot centre [m].
SENSOR_RADIUS = 0.035
#: Calibrated reading against the obstacle's distance from the sensor [m] (decreasing).
TABLE_DISTANCE = np.array([0.0, 0.005, 0.010, 0.015, 0.020, 0.030, 0.040])
TABLE_READING = np.array([4095.0, 2133.33, 1465.73, 601.46, 383.84, 234.93, 158.03])
#: Farthest distance from a sensor [m] at which a reading is trusted (the last table entry).
USEFUL_RANGE = float(TABLE_DISTANCE[-1])
#: The smallest reading taken as an obstacle: what the table gives at :data:`USEFUL_RANGE` (readings
#: are integers).
SEEN_THRESHOLD = float(math.floor(TABLE_READING[-1]))


def _readings(raw: np.ndarray | list[int] | tuple[int, ...]) -> np.ndarray:
    values = np.asarray(raw, dtype=float)
    if values.shape != (NUM_SENSORS,):
        raise ValueError(f'expected {NUM_SENSORS} proximity readings, got shape {values.shape}')
    if not np.isfinite(values).all():
        raise ValueError(f'proximity readings must be finite, got {values.tolist()}')
    return values


def reading_to_distance(raw: np.ndarray | list[int] | tuple[int, ...]) -> np.ndarray:
    """Distance [m] from each sensor to what it sees, (8,); NaN where it sees nothing within range."""
    values = _readings(raw)
    # np.interp needs increasing abscissae: the table reversed.
    distance = np.interp(values, TABLE_READING[::-1], TABLE_DISTANCE[::-1])
    return np.where(values >= SEEN_THRESHOLD, distance, np.nan)


def distance_to_reading(distance: np.ndarray | list[float]) -> np.ndarray:
    """The calibrated reading (8,) ints for obstacles at these distances [m] from the sensors.

    Beyond :data:`USEFUL_RANGE` (or ``inf``: nothing on the axis) the reading is 0.
    """
    d = np.asarray(distance, dtype=float)
    if d.shape != (NUM_SENSORS,):
        raise ValueError(f'expected {NUM_SENSORS} distances, got shape {d.shape}')
    near = np.isfinite(d) & (d <= USEFUL_RANGE)
    reading = np.interp(np.clip(np.where(near, d, 0.0), 0.0, None), TABLE_DISTANCE, TABLE_READING)
    return np.where(near, np.round(reading), 0).astype(int)


def obstacle_points(raw: np.ndarray | list[int] | tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Estimated obstacle points of one reading of the 8 sensors, in the body frame.

    Returns:
        points: (M, 2) [m], one per sensor that sees something within its useful range, on that
            sensor's axis at the distance the table gives.
        angles: (M,) the direction [rad] of those sensors (the points' orientation).
    """
    distance = reading_to_distance(raw)
    seen = np.isfinite(distance)
    angles = SENSOR_ANGLES[seen]
    reach = SENSOR_RADIUS + distance[seen]
    return np.column_stack([reach * np.cos(angles), reach * np.sin(angles)]), angles


def sensor_distances(pose: np.ndarray | tuple[float, float, float], discs: np.ndarray) -> np.ndarray:
    """Distance [m] along each sensor's axis to the nearest disc, (8,); ``inf`` where none is hit.

    Args:
        pose: the robot (x, y, heading) in the world frame [m, m, rad].
        discs: (K, 3) obstacles as discs (x, y, radius) in the same frame [m] (other robots: their
            centre and body radius). A sensor inside a disc reads distance 0.
    """
    x, y, heading = (float(v) for v in pose)
    obstacles = np.asarray(discs, dtype=float).reshape(-1, 3)
    out = np.full(NUM_SENSORS, math.inf)
    if not len(obstacles):
        return out
    world = heading + SENSOR_ANGLES
    direction = np.column_stack([np.cos(world), np.sin(world)])  # (8, 2)
    origin = np.array([x, y]) + SENSOR_RADIUS * direction  # (8, 2)
    offset = origin[:, None, :] - obstacles[None, :, :2]  # (8, K, 2)
    b = np.einsum('sd,skd->sk', direction, offset)
    q = np.einsum('skd,skd->sk', offset, offset) - obstacles[None, :, 2] ** 2
    disc = b * b - q
    with np.errstate(invalid='ignore'):
        t = -b - np.sqrt(disc)
    hit = (disc >= 0) & (t >= 0)
    inside = q <= 0
    t = np.where(inside, 0.0, np.where(hit, t, math.inf))
    return t.min(axis=1)


def readings_from_discs(pose: np.ndarray | tuple[float, float, float], discs: np.ndarray) -> np.ndarray:
    """What the 8 sensors of a robot at ``pose`` read with disc obstacles around it (for the emulator)."""
    return distance_to_reading(sensor_distances(pose, discs))

"""Camera settings files (config/camera/*.yaml): what the vision node (and the rendered camera) use.

A camera file is plain YAML, validated here and turned into node parameters by the orchestrator::

    detector: orb              # orb (the paper's) or aruco
    marker_size_px: 0          # marker side in the image; 0: the robot's body diameter
    source: topic              # topic (rendered frames), a camera index ('0'), or a video file / URL
    calibration_file: ''       # floor calibration YAML, relative to this file; '' = the scenario's ideal camera
    view_margin: 0.25          # ideal camera: floor seen beyond the arena [m]
    render: {noise: 4.0, blur: 0, gradient: 30.0}   # rendered camera only

Unknown keys and bad values raise :class:`CameraConfigError` naming the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class CameraConfigError(ValueError):
    """A camera file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class RenderSettings:
    """How rendered frames look: noise sigma [grey levels], blur kernel [px], lighting gradient."""

    noise: float = 4.0
    blur: int = 0
    gradient: float = 30.0


@dataclass(frozen=True)
class CameraConfig:
    """A validated camera file (see the module docstring); ``calibration_file`` is absolute or ''."""

    detector: str = 'orb'
    marker_size_px: int = 0
    source: str = 'topic'
    calibration_file: str = ''
    view_margin: float = 0.0
    render: RenderSettings = field(default_factory=RenderSettings)

    def vision_parameters(self) -> dict[str, Any]:
        """Parameters of the vision node (iocs_vision.node.VisionNode)."""
        return {'detector': self.detector, 'marker_size_px': self.marker_size_px, 'source': self.source,
                'calibration_file': self.calibration_file, 'view_margin': self.view_margin}

    def camera_parameters(self) -> dict[str, Any]:
        """Parameters of the rendered camera (iocs_vision.node.RenderedCameraNode)."""
        return {'detector': self.detector, 'marker_size_px': self.marker_size_px, 'view_margin': self.view_margin,
                'noise': self.render.noise, 'blur': self.render.blur, 'gradient': self.render.gradient}


_TOP = {'detector', 'marker_size_px', 'source', 'calibration_file', 'view_margin', 'render'}
_RENDER = {'noise', 'blur', 'gradient'}


def parse_camera_config(raw: Any, source: str = '<camera>', base: Path | None = None) -> CameraConfig:
    """Validate a camera mapping; ``calibration_file`` resolves against ``base``."""
    def fail(where: str, message: str) -> CameraConfigError:
        return CameraConfigError(f'{source}: {where}: {message}')

    def number(value: Any, where: str, low: float = 0.0) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < low:
            raise fail(where, f'must be a finite number >= {low:g}, got {value!r}')
        return float(value)

    def integer(value: Any, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise fail(where, f'must be a non-negative integer, got {value!r}')
        return value

    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise fail('(top level)', 'must be a mapping')
    for key in raw:
        if key not in _TOP:
            raise fail(str(key), f'unknown key (allowed: {", ".join(sorted(_TOP))})')
    detector = raw.get('detector', 'orb')
    if detector not in ('orb', 'aruco'):
        raise fail('detector', f'must be orb or aruco, got {detector!r}')
    size = integer(raw.get('marker_size_px', 0), 'marker_size_px')
    if 0 < size < 16:
        raise fail('marker_size_px', f'markers under 16 px cannot be detected, got {size}')
    src = raw.get('source', 'topic')
    if isinstance(src, int) and not isinstance(src, bool):
        src = str(src)
    if not isinstance(src, str) or not src:
        raise fail('source', f"must be 'topic', a camera index or a video file/URL, got {src!r}")
    calibration = raw.get('calibration_file', '') or ''
    if not isinstance(calibration, str):
        raise fail('calibration_file', f'must be a path, got {calibration!r}')
    if calibration:
        path = Path(calibration)
        if not path.is_absolute() and base is not None:
            path = base / path
        if not path.is_file():
            raise fail('calibration_file', f'{path} does not exist')
        calibration = str(path.resolve())
    render_raw = raw.get('render', {}) or {}
    if not isinstance(render_raw, dict):
        raise fail('render', 'must be a mapping')
    for key in render_raw:
        if key not in _RENDER:
            raise fail(f'render.{key}', f'unknown key (allowed: {", ".join(sorted(_RENDER))})')
    render = RenderSettings(noise=number(render_raw.get('noise', 4.0), 'render.noise'),
                            blur=integer(render_raw.get('blur', 0), 'render.blur'),
                            gradient=number(render_raw.get('gradient', 30.0), 'render.gradient', low=-255.0))
    return CameraConfig(detector=detector, marker_size_px=size, source=src, calibration_file=calibration,
                        view_margin=number(raw.get('view_margin', 0.0), 'view_margin'), render=render)


def load_camera_config(path: str | Path) -> CameraConfig:
    """Read and validate a camera file."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise CameraConfigError(f'{path}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise CameraConfigError(f'{path}: not valid YAML: {exc}') from None
    return parse_camera_config(raw, str(path), path.parent)

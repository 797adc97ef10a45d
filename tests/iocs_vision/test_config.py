"""Camera settings files: the shipped ones load, bad ones name the file and the field."""

from pathlib import Path

import pytest
import yaml
from conftest import SCENARIOS

from iocs_vision.config import CameraConfigError, load_camera_config

CAMERA = SCENARIOS.parent / 'camera'


def test_shipped_camera_files_load():
    rendered = load_camera_config(CAMERA / 'rendered.yaml')
    assert rendered.source == 'topic' and rendered.detector == 'orb' and rendered.view_margin == 0.15
    assert rendered.camera_parameters()['noise'] == 4.0
    webcam = load_camera_config(CAMERA / 'webcam.yaml')
    assert webcam.source == '0'  # a string: the vision node opens camera index 0
    assert Path(webcam.calibration_file) == (CAMERA / 'floor.yaml').resolve()  # relative to the camera file
    assert set(webcam.vision_parameters()) == {'detector', 'marker_size_px', 'source', 'calibration_file',
                                               'view_margin'}


@pytest.mark.parametrize(('raw', 'message'), [
    ({'detector': 'sift'}, 'detector: must be orb or aruco'),
    ({'marker_size_px': 8}, 'marker_size_px: markers under 16 px'),
    ({'marker_size_px': 2.5}, 'marker_size_px: must be a non-negative integer'),
    ({'view_margin': -1}, 'view_margin: must be a finite number'),
    ({'render': {'noise': float('nan')}}, 'render.noise'),
    ({'render': {'fog': 1}}, 'render.fog: unknown key'),
    ({'calibration_file': 'nowhere.yaml'}, 'calibration_file: .*nowhere.yaml does not exist'),
    ({'lens': 'wide'}, 'lens: unknown key'),
    ([1, 2], r'\(top level\): must be a mapping'),
])
def test_bad_camera_files_name_the_field(tmp_path, raw, message):
    path = tmp_path / 'cam.yaml'
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(CameraConfigError, match=f'cam.yaml: {message}'):
        load_camera_config(path)


def test_unreadable_camera_files(tmp_path):
    with pytest.raises(CameraConfigError, match='cannot read'):
        load_camera_config(tmp_path / 'absent.yaml')
    (tmp_path / 'broken.yaml').write_text('detector: [orb\n')
    with pytest.raises(CameraConfigError, match='not valid YAML'):
        load_camera_config(tmp_path / 'broken.yaml')


def test_shipped_floor_calibration_loads_and_documents_every_key():
    from iocs_vision.calibration import CALIBRATION_KEYS, load_calibration

    text = (CAMERA / 'floor.yaml').read_text()
    calibration = load_calibration(CAMERA / 'floor.yaml')
    assert calibration.to_world([320.0, 240.0]) == pytest.approx([0.8, 0.6], abs=1e-3)
    assert calibration.camera_matrix is None  # the lens keys are documented, commented out
    for key in CALIBRATION_KEYS:
        assert f'{key}:' in text, key

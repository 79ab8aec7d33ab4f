"""Rig YAML round trip and validation that names the bad key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from fsai_tools.geometry import (
    geodetic_to_enu,
    interpolate_poses,
    matrix_to_quat,
    quat_to_matrix,
    rpy_to_matrix,
)
from fsai_tools.rig import Rig, RigError, default_rig, load_rig, rig_to_dict, save_rig


def test_default_rig_is_a_zed2i_hd720_with_a_vlp16() -> None:
    rig = default_rig()
    assert (rig.left.width, rig.left.height) == (1280, 720)
    assert rig.left.fx == pytest.approx(530)
    assert rig.baseline == pytest.approx(0.12)
    # optical z points forward (x of base_link), slightly down
    z_axis = rig.left.T_base_cam[:3, 2]
    assert z_axis[0] > 0.99 and z_axis[2] < 0
    # the right camera sits 12 cm to the right (negative y) of the left one
    assert rig.right.T_base_cam[1, 3] == pytest.approx(rig.left.T_base_cam[1, 3] - 0.12)


def test_round_trip(tmp_path: Path) -> None:
    rig = default_rig()
    save_rig(rig, tmp_path / 'r.yaml')
    back = load_rig(tmp_path / 'r.yaml')
    assert np.allclose(back.T_cam_lidar, rig.T_cam_lidar, atol=1e-6)
    assert np.allclose(back.left.K, rig.left.K)
    assert back.baseline == pytest.approx(0.12, abs=1e-6)


def test_partial_rigs_are_valid(tmp_path: Path) -> None:
    d = rig_to_dict(default_rig())
    del d['cameras']['right']
    del d['lidar']
    (tmp_path / 'mono.yaml').write_text(yaml.safe_dump(d))
    rig = load_rig(tmp_path / 'mono.yaml')
    assert rig.has('left') and not rig.has('right') and not rig.has('lidar')
    with pytest.raises(RigError, match='no lidar sensor'):
        rig.require('lidar')


@pytest.mark.parametrize(('edit', 'key'), [
    (lambda d: d['cameras']['left'].__setitem__('K', [1, 2, 3]), 'cameras.left.K'),
    (lambda d: d['cameras']['left'].pop('width'), 'cameras.left.width'),
    (lambda d: d['cameras']['left']['T_base_cam'].__setitem__('rotation_xyzw', [0, 0, 0, 2]),
     'cameras.left.T_base_cam.rotation_xyzw'),
    (lambda d: d['cameras']['left'].__setitem__('distortion_model', 'fisheye9'),
     'cameras.left.distortion_model'),
    (lambda d: d['lidar'].pop('T_base_lidar'), 'lidar.T_base_lidar'),
    (lambda d: d['cameras'].__setitem__('middle', {}), 'cameras.middle'),
])
def test_validation_names_the_key(tmp_path: Path, edit, key: str) -> None:
    d = rig_to_dict(default_rig())
    edit(d)
    p = tmp_path / 'bad.yaml'
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(RigError, match=key.replace('.', r'\.')) as err:
        load_rig(p)
    assert str(p) in str(err.value)


def test_rpy_alternative_and_bad_yaml(tmp_path: Path) -> None:
    d = rig_to_dict(default_rig())
    node = d['lidar']['T_base_lidar']
    node.pop('rotation_xyzw')
    node['rpy_deg'] = [0, 0, 90]
    (tmp_path / 'r.yaml').write_text(yaml.safe_dump(d))
    rig = load_rig(tmp_path / 'r.yaml')
    assert np.allclose(rig.lidar.T_base_lidar[:3, :3], rpy_to_matrix(0, 0, np.pi / 2))
    (tmp_path / 'b.yaml').write_text('cameras: [unclosed')
    with pytest.raises(RigError, match='not valid YAML'):
        load_rig(tmp_path / 'b.yaml')


def test_geometry_helpers() -> None:
    r = rpy_to_matrix(0.1, -0.2, 2.5)
    assert np.allclose(quat_to_matrix(matrix_to_quat(r)), r)
    # one thousandth of a degree of latitude is about 111 m north
    enu = geodetic_to_enu(np.array([48.001]), np.array([11.0]), np.array([500.0]),
                          (48.0, 11.0, 500.0))
    assert enu[0, 1] == pytest.approx(111.2, abs=0.2) and abs(enu[0, 0]) < 1e-6
    t = np.array([0, 10, 20])
    out = interpolate_poses(np.array([5, 15, 25]), t, np.array([0.0, 1, 2]), np.zeros(3),
                            np.array([3.1, -3.1, -3.0]))
    assert out[0, 0] == pytest.approx(0.5)
    assert abs(out[0, 2]) == pytest.approx(np.pi, abs=0.05)  # across the wrap, not through 0
    assert np.isnan(out[2]).all()
    assert isinstance(Rig(), Rig)

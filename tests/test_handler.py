"""teledex's MujocoHandler options, on a real MuJoCo model."""

import mujoco
import numpy as np
import pytest

from conftest import rot_z, wait_until
from teledex_rt import ConfigError, MujocoHandler, Session
from teledex_rt.link.phone import app_frame

XML = """
<mujoco>
  <worldbody>
    <body name="target" mocap="true"><geom name="g" type="sphere" size="0.02"/></body>
    <body name="plain" pos="0 0 1"><geom name="plain_geom" type="box" size="0.1 0.1 0.1"/>
      <site name="tip" pos="0 0 0.1"/></body>
  </worldbody>
</mujoco>
"""


def _data(pos, R=np.eye(3), **kw):
    d = {"rotation": R, "position": np.asarray(pos, float), "toggle": False, "button": False, "stale": False}
    d.update(kw)
    return d


@pytest.fixture
def md():
    m = mujoco.MjModel.from_xml_string(XML)
    return m, mujoco.MjData(m)


def test_link_body_moves_a_mocap_body_with_teledex_options(md):
    m, d = md
    h = MujocoHandler(m, d)
    post = np.eye(4)
    post[:3, 3] = [0, 0, 1]
    h.link_body("target", scale=2.0, position_origin=np.array([0.1, 0, 0]), post_transform=post,
                position_limits=[[-1, 1], [-1, 1], [0, 1.1]])
    h.update(None, _data([0.1, 0.2, 0.3], rot_z(np.pi / 2)))
    np.testing.assert_allclose(d.mocap_pos[0], [0.3, 0.4, 1.1])  # z clipped from 1.6
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, rot_z(np.pi / 2).flatten())
    np.testing.assert_allclose(d.mocap_quat[0], q)


def test_disable_and_callbacks(md):
    m, d = md
    h = MujocoHandler(m, d)
    toggles, buttons = [], []
    h.link_site("tip", disable_rot=True, toggle_fn=lambda: toggles.append(1), button_fn=lambda: buttons.append(1),
                vibrate_fn=lambda: True)
    h.link_geom("plain_geom", 1.0, None, None, None, None, None, None, None, None, True)  # positional, disable_pos
    quat_before = m.geom_quat[1].copy()
    pos_before = m.geom_pos[1].copy()
    assert h.update(None, _data([0.5, 0, 0], rot_z(1.0), toggle=True, button=True)) is True
    np.testing.assert_allclose(m.site_pos[0], [0.5, 0, 0])
    np.testing.assert_allclose(m.site_quat[0], [1, 0, 0, 0])
    np.testing.assert_allclose(m.geom_pos[1], pos_before)
    assert not np.allclose(m.geom_quat[1], quat_before)
    h.update(None, _data([0.5, 0, 0], toggle=True, button=False))
    assert toggles == [1] and buttons == [1]  # toggle fires on change, button while held


def test_unknown_names_list_the_valid_ones(md):
    m, d = md
    h = MujocoHandler(m, d)
    with pytest.raises(ConfigError) as e:
        h.link_body("eef_target")
    assert "'target'" in str(e.value) and "'plain'" in str(e.value)
    with pytest.raises(ConfigError, match="'tip'"):
        h.link_site("nope")
    with pytest.raises(ConfigError, match="rotation_origin"):
        h.link_body("target", rotation_origin=np.eye(2))


def test_handler_follows_a_real_phone(md, make_phone):
    m, d = md
    s = Session(port=0, host="127.0.0.1", show_qr=False)
    h = s.add_handler(MujocoHandler(m, d))
    h.link_body("target")
    s.start()
    try:
        phone = make_phone(s.port)
        for i in range(10):
            phone.send(app_frame(np.eye(3), [0.01 * i, 0, 0.2]))
        assert wait_until(lambda: abs(d.mocap_pos[0][0] - 0.09) < 1e-12)
    finally:
        s.stop()

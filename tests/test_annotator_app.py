"""The viser page's wiring, without a browser: the view frame and the gizmo."""

import socket

import numpy as np
import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def app(tmp_path):
    from jaxvl.viz.annotator import AnnotatorSession
    from jaxvl.viz.annotator.app import AnnotatorApp

    session = AnnotatorSession(name="t", category="move", density=6e4)
    a = AnnotatorApp(session, port=_free_port(), out_dir=tmp_path / "task")
    yield a
    a.stop()


def test_view_frame_is_z_up_with_the_words_kept():
    from jaxvl.viz.annotator.app import _M, _view

    # jaxvl y (up) is viser z (up); x stays x; jaxvl z (front -> back) is viser y.
    assert np.allclose(_view([0.1, 0.2, 0.3]), [0.1, 0.3, 0.2])
    assert np.allclose(_M @ _M, np.eye(3))


def test_gizmo_drag_moves_the_object_as_shown(app):
    import viser.transforms as vtf

    from jaxvl.viz.annotator.app import _view

    s = app.session
    s.add_object("mat", size=0.3)
    app.refresh()
    x0 = s.scene.objects[0].x.astype(np.float64)
    c0 = _view(x0.mean(0))
    # Drag: a quarter turn about the view's up axis and a shift, as the client would send.
    R = vtf.SO3.from_z_radians(np.pi / 2)
    app._gizmo.wxyz = R.wxyz
    app._gizmo.position = c0 + np.array([0.1, 0.05, 0.0])
    app._gizmo_moved()
    x1 = s.scene.objects[0].x.astype(np.float64)
    # What the page shows (view coordinates) is the gizmo's rigid motion of what it showed.
    expect = (_view(x0) - c0) @ R.as_matrix().T + c0 + np.array([0.1, 0.05, 0.0])
    assert np.allclose(_view(x1), expect, atol=1e-5)
    # A second update with the same pose changes nothing (the motion is incremental).
    app._gizmo_moved()
    assert np.allclose(s.scene.objects[0].x, x1, atol=1e-6)


def test_page_lists_objects_keyframes_and_tool_sliders(app):
    s = app.session
    s.add_object("cube", color="blue")
    s.save_keyframe()
    s.set_tool("gripper")
    app.refresh()
    assert "cube" in app.sel.options and app.sel.value == "cube"
    assert "blue" in app.objects_md.content
    assert app.kf_pick.options == ("key frame 0",)
    assert [h.label for h in app._pose_sliders][-1] == "Tool gap between fingers"
    assert len(app._pose_sliders) == 7 and len(app._tool_nodes) == 2
    app._pose_sliders[0].value = 0.3
    app._pose_from_sliders()
    assert s.scene.tool_q[0] == pytest.approx(0.3)

"""Renders: camera conventions, where particles land, colours, occlusion, tool bodies,
figures, videos and the `jaxvl render` command."""

import numpy as np
import pytest

from jaxvl.scene import Scene
from jaxvl.scene.builders import cube, sphere
from jaxvl.viz import (
    Body,
    compare_image,
    keyframe_strip,
    make_camera,
    rasterize,
    render_scene,
    save_video,
    show,
    tool_bodies,
    trajectory_frames,
)

RED, BLUE = np.array([0.85, 0.2, 0.2]), np.array([0.2, 0.4, 0.9])


def _scene(x_red=0.35, x_blue=0.65):
    return Scene([
        cube("red cube", (x_red, 0.08, 0.5), 0.12, color="red", density=6e4),
        sphere("blue ball", (x_blue, 0.07, 0.5), 0.06, color="blue", density=6e4),
    ])


@pytest.mark.parametrize("view", ["front", "side", "top", "iso"])
def test_camera_keeps_words_and_pictures_in_agreement(view):
    cam = make_camera(view, 320, 240)
    c = np.array([0.5, 0.1, 0.5])
    u0, v0, d0 = cam.project(c[None])
    ux, _, _ = cam.project((c + [0.1, 0, 0])[None])
    _, vy, _ = cam.project((c + [0, 0.1, 0])[None])
    uz, vz, dz = cam.project((c + [0, 0, 0.1])[None])
    if view == "side":
        # Standing at the right of the table and facing left, the front is on the left.
        assert uz[0] > u0[0]
        _, _, dx = cam.project((c + [0.1, 0, 0])[None])
        assert ux[0] == pytest.approx(u0[0], abs=1e-6) and dx[0] < d0[0]  # +x comes nearer
    else:
        assert ux[0] > u0[0]  # +x (right) appears to the right
    if view != "top":  # the top camera looks down y
        assert vy[0] < v0[0]  # +y (up) appears higher in the picture
    if view in ("front", "iso"):
        assert dz[0] > d0[0]  # +z (back) is farther away
    if view == "top":
        assert vz[0] < v0[0]  # the back is at the top of a map view
    assert d0[0] > 0


def test_workspace_fits_in_every_preset():
    lo, hi = np.zeros(3), np.array([1.0, 0.35, 1.0])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    for view in ("front", "side", "top", "iso"):
        cam = make_camera(view, 200, 150)
        u, v, d = cam.project(corners)
        assert np.all(d > 0) and np.all((u >= -0.5) & (u <= 199.5) & (v >= -0.5) & (v <= 149.5))


def test_particles_land_where_projected_and_nowhere_else():
    s = _scene()
    cam = make_camera("front", 320, 240)
    empty = rasterize(cam, np.zeros((0, 3)), np.zeros((0, 3)))
    r = rasterize(cam, s.positions(), s.colors())
    assert r.image.shape == (240, 320, 3) and r.particle.shape == (240, 320)
    covered = r.particle >= 0
    # Every particle's centre pixel is covered (by it or a nearer one).
    u, v, _ = cam.project(s.positions())
    assert covered[np.round(v).astype(int), np.round(u).astype(int)].all()
    # Away from the particles the picture is the empty floor (the shadow aside, which only
    # darkens the floor below the objects).
    far = ~covered & (np.abs(r.image - empty.image).max(axis=2) > 1e-9)
    lo_v, hi_v = np.floor(v.min()) - 40, np.ceil(v.max()) + 60
    lo_u, hi_u = np.floor(u.min()) - 40, np.ceil(u.max()) + 40
    rows, cols = np.nonzero(far)
    assert np.all((rows >= lo_v) & (rows <= hi_v) & (cols >= lo_u) & (cols <= hi_u))


def test_pixels_take_their_objects_colour():
    s = _scene()
    r = rasterize(make_camera("iso", 320, 240), s.positions(), s.colors())
    ids = s.object_ids()
    for k, rgb in enumerate((RED, BLUE)):
        mask = (r.particle >= 0) & (ids[np.maximum(r.particle, 0)] == k)
        assert mask.sum() > 50
        px = r.image[mask]
        # Shading scales the colour and adds a white highlight: the mean pixel colour points
        # the same way as the object's colour once the grey (highlight) part is removed.
        mean = px.mean(axis=0) - px.mean(axis=0).min()
        ref = rgb - rgb.min()
        cos = mean @ ref / (np.linalg.norm(mean) * np.linalg.norm(ref))
        assert cos > 0.97, (k, mean, ref)


def test_moved_object_moves_in_the_picture():
    cam = make_camera("front", 320, 240)
    cols = []
    for x_red in (0.3, 0.45):
        s = Scene([cube("c", (x_red, 0.08, 0.5), 0.1, color="red", density=6e4)])
        r = rasterize(cam, s.positions(), s.colors())
        cols.append(np.nonzero(r.particle >= 0)[1].mean())
    u_a, _, _ = cam.project(np.array([[0.3, 0.08, 0.5], [0.45, 0.08, 0.5]]))
    # The silhouette's centre follows the projected centre within 3 px (perspective makes
    # the near face slightly larger than the far one, which shifts the mean a little).
    assert cols[1] - cols[0] == pytest.approx(u_a[1] - u_a[0], abs=3.0)


def test_near_object_hides_far_one():
    cam = make_camera("front", 200, 160)
    near = sphere("near", (0.5, 0.1, 0.35), 0.05, color="red", density=8e4)
    far = sphere("far", (0.5, 0.1, 0.7), 0.08, color="blue", density=8e4)
    s = Scene([near, far])
    r = rasterize(cam, s.positions(), s.colors())
    u, v, _ = cam.project(np.array([[0.5, 0.1, 0.35]]))
    pid = r.particle[int(np.rint(v[0])), int(np.rint(u[0]))]
    assert pid >= 0 and s.object_ids()[pid] == 0


def test_tool_bodies_are_drawn_on_their_surfaces():
    cam = make_camera("iso", 240, 180)
    box = Body("box", (0.1, 0.02, 0.05), (0.5, 0.3, 0.5), np.eye(3))
    r = rasterize(cam, np.zeros((0, 3)), np.zeros((0, 3)), bodies=[box])
    assert r.tool.sum() > 100
    rows, cols = np.nonzero(r.tool)
    rays = cam.pixel_rays()[rows, cols]
    pts = cam.eye[None, :] + r.depth[rows, cols][:, None] * rays
    # The ray march stops within 1e-4 of the surface; finite differences add nothing.
    assert np.abs(box.sdf(pts)).max() < 2e-3


def test_tool_bodies_follow_the_simulator_poses():
    bodies = tool_bodies("gripper", (0.5, 0.3, 0.5, 0.0, 0.0, 0.0, 0.2))
    assert [b.kind for b in bodies] == ["box", "box"]
    assert np.allclose(sorted(b.pos[0] for b in bodies), [0.4, 0.6], atol=1e-6)
    with pytest.raises(ValueError, match="7-vector"):
        tool_bodies("gripper", np.zeros(6))


def test_scene_render_with_tool_and_labels():
    s = _scene()
    s = Scene(s.objects, "rolling_pin", np.array([0.5, 0.3, 0.5, 0.0, 0.0, np.pi / 2]))
    img = render_scene(s, view="iso", width=320, height=240, title="scene")
    plain = render_scene(s, view="iso", width=320, height=240, tool=False, labels=False)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert np.abs(img.astype(int) - plain.astype(int)).sum() > 0


def test_bad_input_is_named():
    cam = make_camera("front", 64, 48)
    with pytest.raises(ValueError, match="not finite"):
        rasterize(cam, np.array([[np.nan, 0, 0]]), np.ones(3))
    with pytest.raises(ValueError, match="unknown"):
        make_camera("bird", 64, 48)
    with pytest.raises(ValueError, match="do not match"):
        rasterize(cam, np.zeros((3, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="body kind"):
        Body("cone", (1.0,), np.zeros(3), np.eye(3))


def test_keyframe_strip_and_compare():
    a, b = _scene(), _scene(0.45, 0.7)
    strip = keyframe_strip([a, b, a], ["move the cube right", "and back"], panel_width=200,
                           panel_height=150)
    two = keyframe_strip([a, b], ["move the cube right"], panel_width=200, panel_height=150)
    assert strip.shape[0] == two.shape[0] and strip.shape[1] > two.shape[1]
    with pytest.raises(ValueError, match="instructions"):
        keyframe_strip([a, b], [], panel_width=200, panel_height=150)
    cmp = compare_image(a, b, panel_width=200, panel_height=150, caption="IoU 0.5")
    assert cmp.shape[1] == 2 * 200 + 30
    pts = compare_image((a.positions(), a.colors()), (b.positions(), b.colors()),
                        panel_width=200, panel_height=150)
    assert pts.shape == (150 + 12, 430, 3)


def test_trajectory_to_gif(tmp_path):
    import imageio.v3 as iio

    s = _scene()
    xs = np.stack([s.positions() + np.array([0.02 * t, 0.0, 0.0]) for t in range(5)])
    frames = trajectory_frames(xs, s.colors(), width=160, height=120, every=2)
    assert len(frames) == 3  # 0, 2, 4
    path = save_video(frames, tmp_path / "t.gif", fps=5)
    back = iio.imread(path, index=None)
    assert back.shape[0] == 3 and back.shape[1:3] == (120, 160)
    with pytest.raises(ValueError, match="gif or .mp4"):
        save_video(frames, tmp_path / "t.avi")


def test_a_trajectory_draws_each_frames_own_tool(tmp_path):
    """A stage whose sub-stages use different tools: one name and one pose per frame, each
    frame drawn with its own tool (here a pusher, then a knife, then none), and a stored
    trajectory.npz with tool_<j>/tool_q_<j> renders with its tools."""
    from jaxvl.sim import get_tool
    from jaxvl.viz.results import render_result, trajectory_tools

    s = _scene()
    xs = np.stack([s.positions()] * 6)
    push, knife = get_tool("pusher"), get_tool("knife")
    qp = np.tile(np.asarray(push.default_pose, np.float32), (3, 1))
    qk = np.tile(np.asarray(knife.default_pose, np.float32), (2, 1))
    names = ["pusher"] * 3 + ["knife"] * 2 + [None]
    poses = list(qp) + list(qk) + [np.zeros(1)]
    kw = {"width": 120, "height": 90, "bounds": "workspace"}
    bare = trajectory_frames(xs, s.colors(), **kw)
    drawn = trajectory_frames(xs, s.colors(), tool=names, tool_q=poses, **kw)
    # the particles stand still, so a frame differs from its bare twin by its tool alone
    changed = [not np.array_equal(a, b) for a, b in zip(bare, drawn)]
    assert changed == [True] * 5 + [False]
    # where the tool is drawn (frames differ in their step caption, so compare the masks)
    mask = [np.any(a != b, axis=-1) for a, b in zip(bare, drawn)]
    assert np.array_equal(mask[0], mask[2]) and not np.array_equal(mask[2], mask[3])
    with pytest.raises(ValueError, match="one tool name and one pose per frame"):
        trajectory_frames(xs, s.colors(), tool=names[:4], tool_q=poses, **kw)

    arrays = {"x": xs[:5], "tool_0": np.array("pusher"), "tool_q_0": qp,
              "tool_1": np.array("knife"), "tool_q_1": qk}
    got_names, got_poses = trajectory_tools(arrays, 5)
    assert got_names == names[:5] and np.array_equal(np.stack(got_poses[3:]), qk)
    assert trajectory_tools(arrays, 6) == (None, None)  # they must add up to the frames
    assert trajectory_tools({"x": xs}, 6) == (None, None)  # an archive without tools
    np.savez(tmp_path / "trajectory.npz", colors=s.colors(), **arrays)
    out = render_result(tmp_path / "trajectory.npz", tmp_path / "t.gif")
    assert out.exists()


def test_mp4_falls_back_to_gif_without_ffmpeg(tmp_path):
    from jaxvl.viz import has_mp4

    if has_mp4():
        pytest.skip("imageio-ffmpeg is installed; MP4 is written as asked")
    frames = [np.zeros((32, 32, 3), np.uint8), np.full((32, 32, 3), 255, np.uint8)]
    with pytest.warns(UserWarning, match="imageio-ffmpeg"):
        path = save_video(frames, tmp_path / "v.mp4")
    assert path.suffix == ".gif" and path.exists()


def test_show_returns_the_image_outside_notebooks():
    img = show(_scene(), width=96, height=72)
    assert img.shape == (72, 96, 3)
    with pytest.raises(TypeError, match="cannot show"):
        show(42)


def _task(tmp_path):
    from jaxvl.sim import SimConfig
    from jaxvl.tasks import Stage, Task, save_task, sim_dict

    cfg = SimConfig.reduced()
    a = Scene([cube("red cube", (0.4, cfg.lower + 0.05, 0.5), 0.08, color="red", density=6e4)])
    b = Scene([a.objects[0].replace(x=a.objects[0].x + np.array([0.1, 0.0, 0.0], np.float32))])
    st = Stage("push the red cube right", 'stage(sample("pusher"), optimize(require(similar('
               '"all", goal("all")))))', "pusher", 20, 0.5)
    return save_task(Task("cube_push", "move", [a, b], [st], sim_dict(cfg)), tmp_path / "task")


def test_render_cli_task_and_results(tmp_path, capsys):
    import imageio.v3 as iio

    from jaxvl.cli.main import main

    task = _task(tmp_path)
    out = tmp_path / "strip.png"
    assert main(["render", str(task), "--out", str(out), "--view", "front"]) == 0
    assert iio.imread(out).shape[2] in (3, 4)
    res = tmp_path / "results"
    res.mkdir()
    from jaxvl.tasks import load_task

    t = load_task(task)
    np.savez(res / "final_state.npz", x=t.keyframes[0].positions(), colors=t.keyframes[0].colors(),
             object_ids=t.keyframes[0].object_ids(), x_goal=t.keyframes[1].positions())
    assert main(["render", str(res)]) == 0
    assert (res / "final_vs_goal.png").is_file()
    np.savez(res / "traj.npz", x=np.stack([t.keyframes[0].positions()] * 3))
    assert main(["render", str(res / "traj.npz"), "--out", str(tmp_path / "traj.gif")]) == 0
    assert iio.imread(tmp_path / "traj.gif", index=None).shape[0] == 3
    capsys.readouterr()
    assert main(["render", str(tmp_path / "missing")]) == 2
    assert "missing is neither a file or directory nor a task" in capsys.readouterr().err


def test_render_cli_takes_a_task_name_as_solve_does(tmp_path, capsys):
    """`jaxvl render cut_half` draws the dataset's task of that name, as `jaxvl solve
    cut_half` solves it; a path that exists wins over a task name."""
    import imageio.v3 as iio

    from jaxvl.cli.main import main
    from jaxvl.cli.solve import REPO_DATASET

    out = tmp_path / "strip.png"
    assert main(["render", "cut_half", "--out", str(out), "--frame", "0"]) == 0
    assert iio.imread(out).ndim == 3
    assert str(out) in capsys.readouterr().out
    # a trajectory with a NaN in it (a diverged rollout) is named, not drawn
    x = np.random.default_rng(0).random((3, 10, 3))
    x[1, 2, 0] = np.nan
    np.savez(tmp_path / "nan.npz", x=x)
    assert main(["render", str(tmp_path / "nan.npz"), "--out", str(tmp_path / "n.gif")]) == 2
    assert ("nan.npz: positions 'x' hold NaN or inf (1 of 90 values, the first at frame 1, "
            "particle 2)") in capsys.readouterr().err
    assert not (tmp_path / "n.gif").exists()
    # PNG bytes are never written under another image's name
    assert main(["render", "cut_half", "--out", str(tmp_path / "strip.jpg"), "--frame", "0"]) == 2
    assert "strip.jpg must end in .png" in capsys.readouterr().err
    (tmp_path / "a_file").write_text("")  # a folder that cannot be made: the path, in words
    assert main(["render", "cut_half", "--out", str(tmp_path / "a_file" / "x.png")]) == 2
    err = capsys.readouterr().err
    assert f"jaxvl render: cannot use '{tmp_path / 'a_file'}" in err and "Errno" not in err
    assert not (tmp_path / "strip.jpg").exists()
    assert (REPO_DATASET / "cut_half" / "task.json").is_file()


def test_a_committed_result_renders_from_its_last_stage(tmp_path):
    """A results directory as committed (no final_state.npz, which is not tracked) draws
    its last stage's solution.npz: that stage's final state next to its goal, with the
    summary's caption, into the results directory."""
    import imageio.v3 as iio

    from jaxvl.tasks import load_task
    from jaxvl.viz.results import find_npz, render_result

    t = load_task(_task(tmp_path))
    res = tmp_path / "results"
    for k, frame in enumerate(t.keyframes):
        (res / f"stage_{k:02d}").mkdir(parents=True)
        np.savez(res / f"stage_{k:02d}" / "solution.npz", x_final=frame.positions(),
                 colors=frame.colors(), object_ids=frame.object_ids(),
                 x_goal=t.keyframes[-1].positions())
    (res / "summary.json").write_text('{"task": "cube_push", "method": "ours", '
                                      '"final": {"iou": 0.5, "success": true}}')
    assert find_npz(res) == res / "stage_01" / "solution.npz"
    out = render_result(res)
    assert out == res / "final_vs_goal.png" and iio.imread(out).shape[2] in (3, 4)
    # The same picture as a final_state.npz of the last stage's state gives.
    ref = tmp_path / "ref"
    ref.mkdir()
    (ref / "summary.json").write_text((res / "summary.json").read_text())
    last = t.keyframes[-1]
    np.savez(ref / "final_state.npz", x=last.positions(), colors=last.colors(),
             object_ids=last.object_ids(), x_goal=last.positions())
    np.testing.assert_array_equal(iio.imread(out), iio.imread(render_result(ref)))

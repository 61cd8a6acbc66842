"""The annotator's browser page: viser widgets wired to `AnnotatorSession` methods.

The page has a 3D view (the objects as particle clouds, the floor, the tool's bodies, a
transform gizmo on the selected object) and a side panel of numbered folders that follow
the work in order: 1 add objects, 2 edit the selected one, 3 tool and physics, 4 key
frames, 5 stage instructions, 6 save or load the task. A message line at the top says
what the last action did, or what went wrong and how to fix it.

Frames: viser's 3D view is z-up. A jaxvl point (x, y, z) (y up, z front -> back) is shown
at (x, z, y), so that left, right, front, back and up in the browser agree with the words
of the task (the same convention as `jaxvl.viz.camera`). `_M` is that swap; it maps
rotations as R_view = M R M.

viser is imported here only; this module is loaded by `run_annotator` when the `gui`
extra is installed.
"""

from __future__ import annotations

import threading
import time
import traceback
from pathlib import Path

import numpy as np

from jaxvl.scene.core import PALETTE, SceneError
from jaxvl.viz.annotator.session import CARVE_SHAPES, SHAPES, AnnotatorSession, default_program

try:
    import viser
    import viser.transforms as vtf
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "the annotator needs viser, from the 'gui' extra: pip install 'jaxvl[gui]' "
        f"(or pip install viser); import failed: {e}"
    ) from None

_M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
_NO_TOOL = "(no tool)"
_POSE_LABELS = {
    "rigid": ["x", "y (height)", "z", "roll (about x)", "pitch (about y)", "yaw (about z)"],
    "gripper": ["x", "y (height)", "z", "roll (about x)", "pitch (about y)", "yaw (about z)",
                "gap between fingers"],
    "pair": [f"{w} body {k}" for k in (1, 2) for w in
             ("x", "y (height)", "z", "roll", "pitch", "yaw")],
}

HELP = """\
**How to build a task.** A task is a sequence of *key frames* (3D scenes of soft
objects) with an *instruction* for each step from one key frame to the next.

1. **Add objects** (folder 1) and arrange them: select one (folder 2) and drag the arrows
   and rings of the gizmo in the 3D view, or use the move buttons.
2. **Save as new key frame** (folder 4): this is the start scene.
3. Change the scene into the goal: move objects, drive a **tool** or **push** an object and
   **run the simulator** (folder 3). Save another key frame.
4. Write what should happen in each **stage** (folder 5), then **Save task** (folder 6).

Axes: x left -> right, y up, z front -> back. Mouse: drag to orbit, right-drag to pan,
scroll to zoom.
"""


def _empty_strip() -> np.ndarray:
    from jaxvl.viz.draw import Canvas, blank

    c = Canvas(blank(360, 40, (248, 248, 250)))
    c.text((180, 20), "no key frames yet", 14, (130, 130, 140), anchor="mm")
    return c.array()


_EMPTY_STRIP = _empty_strip()


def _view(p) -> np.ndarray:
    return np.asarray(p, np.float64) @ _M.T


def _rgb255(color: str) -> tuple[int, int, int]:
    return tuple(round(c * 255) for c in PALETTE[color])


class AnnotatorApp:
    """A viser server showing and editing one `AnnotatorSession`.

    Args:
        session: the session to edit.
        host, port: where to serve the page.
        out_dir: default folder the task is saved to (default: ./tasks/<task name>).
    """

    def __init__(self, session: AnnotatorSession, *, host: str = "127.0.0.1",
                 port: int = 8080, out_dir=None):
        self.session = session
        self.lock = threading.RLock()
        self.server = viser.ViserServer(host=host, port=port, label="jaxvl annotator",
                                        verbose=False)
        self.host = host
        self.out_dir = Path(out_dir) if out_dir is not None else Path("tasks") / session.name
        self._object_nodes: dict[str, object] = {}
        self._tool_nodes: list = []
        self._gizmo = None
        self._gizmo_rot = np.eye(3)
        self._pose_sliders: list = []
        self._syncing = False
        self._build_scene()
        self._build_gui()
        self.refresh()

    # ------------------------------------------------------------------ basics

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "localhost") else self.host
        return f"http://{host}:{self.port}"

    def serve_forever(self) -> None:
        """Block until interrupted (Ctrl-C), then stop the server."""
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            print("stopping the annotator", flush=True)
        finally:
            self.stop()

    def stop(self) -> None:
        self.server.stop()

    def _message(self, text: str, ok: bool = True) -> None:
        """Show the outcome of an action at the top of the panel; problems also pop up
        as a notification, which stays visible wherever the panel is scrolled."""
        icon = "OK:" if ok else "**Problem:**"
        self.msg.content = f"{icon} {text}"
        if not ok:
            for client in self.server.get_clients().values():
                client.add_notification("Problem", text, color="red", auto_close_seconds=12.0)

    def _action(self, fn, describe=None, redraw: bool = True):
        """Wrap a GUI callback: lock, run, report success or the error, redraw (unless
        `redraw` is False: typing in a text field must stay cheap)."""

        def run(_event=None):
            with self.lock:
                try:
                    result = fn()
                except (SceneError, ValueError, KeyError, TypeError) as e:
                    self._message(str(e), ok=False)
                except Exception as e:  # noqa: BLE001 - the page must survive any failure
                    traceback.print_exc()
                    self._message(f"unexpected error: {type(e).__name__}: {e}", ok=False)
                else:
                    if describe is not None:
                        self._message(describe(result) if callable(describe) else describe)
                finally:
                    if redraw:
                        self.refresh()

        return run

    # ------------------------------------------------------------------ 3D scene

    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        floor = self.session.floor
        self._floor_grid = sc.add_grid("/floor", width=1.0, height=1.0, plane="xy", cell_size=0.1,
                    position=(0.5, 0.5, floor), plane_color=(235, 236, 240), plane_opacity=1.0,
                    cell_color=(190, 192, 198), section_color=(150, 152, 160))
        for name, axis, color in (("x", (1, 0, 0), (200, 40, 40)), ("y", (0, 1, 0), (30, 150, 50)),
                                  ("z", (0, 0, 1), (40, 80, 210))):
            end = _view(np.asarray(axis, float) * 0.15)
            seg = np.array([[[0.0, 0.0, floor], end + [0.0, 0.0, floor]]])
            sc.add_line_segments(f"/axes/{name}", points=seg, colors=color, thickness=3.0,
                                 thickness_units="screen")
            sc.add_label(f"/axes/{name}_label", text=f"{name}", position=end * 1.15 + [0, 0, floor])
        self.server.initial_camera.position = (0.95, -0.3, 0.62)
        self.server.initial_camera.look_at = (0.5, 0.5, floor)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    def _point_size(self) -> float:
        d = self.session.density
        from jaxvl.scene.builders import spacing

        return 1.1 * spacing(d)

    def _draw_objects(self) -> None:
        sc = self.server.scene
        live = set()
        size = self._point_size()
        for i, o in enumerate(self.session.scene.objects):
            key = f"/objects/{i}"
            live.add(key)
            self._object_nodes[key] = sc.add_point_cloud(
                key, points=_view(o.x).astype(np.float32), colors=_rgb255(o.color),
                point_size=size, point_shape="circle", precision="float32")
            top = o.x.mean(axis=0).astype(np.float64)
            top[1] = float(o.x[:, 1].max()) + 0.03
            label = f"[{o.name}]" if o.name == self.session.selected else o.name
            self._object_nodes[key + "_label"] = sc.add_label(key + "_label", text=label,
                                                              position=_view(top))
            live.add(key + "_label")
        for key in list(self._object_nodes):
            if key not in live:
                self._object_nodes.pop(key).remove()

    def _draw_tool(self) -> None:
        import trimesh

        for h in self._tool_nodes:
            h.remove()
        self._tool_nodes = []
        sc = self.session.scene
        if sc.tool is None or sc.tool_q is None:
            return
        from jaxvl.viz.render import tool_bodies

        for k, b in enumerate(tool_bodies(sc.tool, sc.tool_q)):
            if b.kind == "box":
                mesh = trimesh.creation.box(extents=2 * np.asarray(b.size[:3]))
            elif b.kind == "sphere":
                mesh = trimesh.creation.icosphere(subdivisions=2, radius=b.size[0])
            elif b.kind == "capsule":
                mesh = trimesh.creation.capsule(height=2 * b.size[1], radius=b.size[0],
                                                count=[16, 16])
                mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
            else:
                mesh = trimesh.creation.cylinder(radius=b.size[0], height=2 * b.size[1],
                                                 sections=24)
                mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
            world = np.asarray(mesh.vertices) @ b.rot.T + b.pos
            # The y/z swap mirrors the mesh, so the faces turn the other way round.
            faces = np.asarray(mesh.faces)[:, ::-1]
            self._tool_nodes.append(self.server.scene.add_mesh_simple(
                f"/tool/{k}", vertices=_view(world).astype(np.float32), faces=faces,
                color=(150, 158, 178), opacity=0.85))

    def _draw_gizmo(self) -> None:
        name = self.session.selected
        if name is None:
            if self._gizmo is not None:
                self._gizmo.visible = False
            return
        c = _view(self.session.center_of(name))
        if self._gizmo is None:
            self._gizmo = self.server.scene.add_transform_controls(
                "/gizmo", scale=0.18, line_width=3.0, depth_test=False, position=c)

            @self._gizmo.on_update
            def _(event):
                if self._syncing:
                    return
                with self.lock:
                    phase = getattr(event, "phase", "update")
                    if phase == "start":
                        self.session.checkpoint()
                    self._gizmo_moved()
                    if phase == "end":
                        self.refresh()

        self._syncing = True
        try:
            self._gizmo.position = c
            self._gizmo.wxyz = (1.0, 0.0, 0.0, 0.0)
            self._gizmo.visible = True
        finally:
            self._syncing = False
        self._gizmo_rot = np.eye(3)

    def _gizmo_moved(self) -> None:
        name = self.session.selected
        if name is None:
            return
        R_view = vtf.SO3(np.asarray(self._gizmo.wxyz)).as_matrix()
        delta_view = R_view @ self._gizmo_rot.T
        self._gizmo_rot = R_view
        center = _M @ np.asarray(self._gizmo.position, np.float64)
        try:
            self.session.transform(_M @ delta_view @ _M, center, record=False)
        except (SceneError, ValueError) as e:
            self._message(str(e), ok=False)
            return
        self._draw_objects()
        self._update_selected_fields()

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        gui.add_markdown("## jaxvl task annotator")
        self.msg = gui.add_markdown("Ready. Start with **1. Add an object**. New here? Open "
                                    "**Help** for the four steps.")
        with gui.add_folder("Help", expand_by_default=False):
            gui.add_markdown(HELP)
        s = self.session

        with gui.add_folder("1. Add an object"):
            self.add_shape = gui.add_dropdown("Shape", list(SHAPES), initial_value="cube",
                                              hint="rope, sphere, cube, cylinder or mat")
            self.add_size = gui.add_slider("Size", min=0.04, max=0.5, step=0.01, initial_value=0.15,
                                           hint="cube edge, sphere/cylinder diameter, rope length, "
                                                "mat width")
            self.add_color = gui.add_dropdown("Colour", sorted(PALETTE), initial_value="red")
            self.add_material = gui.add_dropdown("Material", self._materials(),
                                                 initial_value="dough")
            self.add_xz = gui.add_vector2("Position x, z", (0.5, 0.5), min=(0.0, 0.0),
                                          max=(1.0, 1.0), step=0.01,
                                          hint="x left->right, z front->back; the object "
                                               "rests on the floor")
            self.add_name = gui.add_text("Name (optional)", "")
            self.add_button = gui.add_button("Add object", color="green", icon=viser.Icon.PLUS)
            self.add_button.on_click(self._action(self._add_object, lambda n: f"added {n!r}"))

        with gui.add_folder("2. Edit the selected object"):
            gui.add_markdown("Pick an object below, then drag the gizmo in the 3D view (arrows "
                             "move, rings rotate) or use these controls.")
            self.objects_md = gui.add_markdown("")
            self.sel = gui.add_dropdown("Selected object", ["(none)"], initial_value="(none)",
                                        hint="drag the gizmo in the 3D view to move or rotate it")
            self.sel.on_update(self._guarded(self._action(self._select)))
            self.sel_center = gui.add_vector3("Centre (x, y, z)", (0.5, 0.1, 0.5), step=0.01)
            self.sel_center.on_update(self._guarded(self._action(
                lambda: s.set_center(self.sel_center.value), "moved")))
            self.move_step = gui.add_number("Move step", 0.05, min=0.005, max=0.5, step=0.005)
            self.move_buttons = gui.add_button_group(
                "Move", ["left", "right", "front", "back", "down", "up"])
            self.move_buttons.on_click(self._move_clicked)
            self.rot_deg = gui.add_vector3("Rotate by (degrees about x, y, z)", (0.0, 90.0, 0.0),
                                           step=5.0)
            gui.add_button("Rotate").on_click(self._action(
                lambda: s.rotate(np.radians(self.rot_deg.value)), "rotated"))
            self.new_name = gui.add_text("New name", "")
            gui.add_button("Rename").on_click(self._action(
                lambda: s.rename(self.new_name.value), "renamed"))
            self.sel_color = gui.add_dropdown("Change colour", sorted(PALETTE), initial_value="red")
            gui.add_button("Apply colour").on_click(self._action(
                lambda: s.recolor(self.sel_color.value), "colour changed"))
            self.sel_material = gui.add_dropdown("Change material", self._materials(),
                                                 initial_value="dough")
            gui.add_button("Apply material").on_click(self._action(
                lambda: s.set_material(self.sel_material.value), "material changed"))
            gui.add_button("Delete object", color="red", icon=viser.Icon.TRASH).on_click(
                self._action(lambda: s.delete(), "deleted"))
            with gui.add_folder("Carve", expand_by_default=False):
                gui.add_markdown("Remove the particles inside a shape from the selected object.")
                self.carve_shape = gui.add_dropdown("Carving shape", list(CARVE_SHAPES),
                                                    initial_value="sphere")
                self.carve_size = gui.add_slider("Carving size", min=0.02, max=0.4, step=0.01,
                                                 initial_value=0.08)
                self.carve_center = gui.add_vector3("Carving centre", (0.5, 0.2, 0.5), step=0.01)
                gui.add_button("Use the object's top as centre").on_click(self._action(
                    self._carve_at_top))
                gui.add_button("Carve").on_click(self._action(
                    lambda: s.carve(self.carve_shape.value, self.carve_center.value,
                                    self.carve_size.value),
                    lambda n: f"carved away {n} particles"))
                gui.add_button("Carve with the tool's bodies").on_click(self._action(
                    s.carve_with_tool, lambda n: f"the tool carved away {n} particles"))
            with gui.add_folder("Merge or split", expand_by_default=False):
                self.merge_with = gui.add_dropdown("Merge with", ["(none)"], initial_value="(none)")
                gui.add_button("Merge").on_click(self._action(
                    lambda: s.merge(self.merge_with.value), lambda n: f"merged into {n!r}"))
                self.split_how = gui.add_dropdown(
                    "Split", ["along x", "along y", "along z", "into connected pieces"],
                    initial_value="along x")
                gui.add_button("Split").on_click(self._action(self._split,
                                                              lambda r: f"split into {r}"))
            gui.add_button("Undo last edit", icon=viser.Icon.ARROW_BACK_UP).on_click(
                self._action(self._undo, "undone"))

        with gui.add_folder("3. Tool and physics"):
            gui.add_markdown("Pick a tool and place it with the pose sliders. **Run simulator** "
                             "moves it by *Tool motion per step* each step, with physics; the "
                             "**magic push** drags the selected object instead. The result "
                             "becomes the scene (undo to go back).")
            self.tool = gui.add_dropdown("Tool", [_NO_TOOL] + self._tools(),
                                         initial_value=_NO_TOOL)
            self.tool.on_update(self._guarded(self._action(self._tool_changed)))
            self.pose_folder = gui.add_folder("Tool pose", expand_by_default=True)
            with gui.add_folder("Drive the tool", expand_by_default=True):
                self.drive_xyz = gui.add_vector3("Tool motion per step (x, y, z)", (0.0, -1.0, 0.0),
                                                 min=(-1, -1, -1), max=(1, 1, 1), step=0.1,
                                                 hint="actions in [-1, 1]; 1 = 0.015 per step")
                self.drive_grip = gui.add_slider("Gripper: close (-) / open (+)", min=-1.0,
                                                 max=1.0, step=0.1, initial_value=0.0)
            self.steps = gui.add_number("Simulation steps", 20, min=1, max=400, step=1)
            gui.add_button("Run simulator with the tool", icon=viser.Icon.PLAYER_PLAY).on_click(
                self._action(self._run_tool, lambda r: r.summary()))
            self.push = gui.add_vector3("Magic push of the selected object (dx, dy, dz)",
                                        (0.08, 0.0, 0.0), step=0.01,
                                        hint="drags the selected object by this much during the "
                                             "run, with physics")
            gui.add_button("Push selected object (magic force)",
                           icon=viser.Icon.HAND_FINGER).on_click(
                self._action(lambda: s.simulate(int(self.steps.value), push=self.push.value),
                             lambda r: r.summary()))
            gui.add_button("Replay last run").on_click(self._action(self._replay))
            gui.add_button("Save last run as GIF").on_click(self._action(
                lambda: s.save_last_run(Path(self.path.value.strip() or self.out_dir).parent
                                        / f"{s.name}_last_run.gif"),
                lambda p: f"animation written to {p}"))
            gui.add_button("Check stability").on_click(self._action(
                self._check_stability))

        with gui.add_folder("4. Key frames"):
            self.kf_md = gui.add_markdown("")
            gui.add_button("Save as new key frame", color="blue",
                           icon=viser.Icon.DEVICE_FLOPPY).on_click(
                self._action(s.save_keyframe, lambda k: f"saved key frame {k}"))
            self.kf_pick = gui.add_dropdown("Key frame", ["(none)"], initial_value="(none)")
            gui.add_button("Open key frame").on_click(self._action(
                lambda: s.open_keyframe(self._kf_index()), "opened the key frame for editing"))
            gui.add_button("Replace key frame with current scene").on_click(self._action(
                lambda: s.replace_keyframe(self._kf_index()), "key frame replaced"))
            gui.add_button("Delete key frame", color="red").on_click(self._action(
                lambda: s.delete_keyframe(self._kf_index()), "key frame deleted"))
            self.strip = gui.add_image(_EMPTY_STRIP, label="Key-frame strip", format="png")

        with gui.add_folder("5. Stages (instructions)"):
            gui.add_markdown("Stage k goes from key frame k to key frame k+1.")
            self.stage_pick = gui.add_dropdown("Stage", ["(none)"], initial_value="(none)")
            self.stage_pick.on_update(self._guarded(self._action(self._load_stage_fields)))
            self.instruction = gui.add_text("Instruction", "", multiline=True,
                                            hint="what should happen in this stage, in words")
            self.program = gui.add_text("Program", "", multiline=True,
                                        hint="the optimisation program in the jaxvl DSL")
            self.stage_tool = gui.add_dropdown("Stage tool", self._tools(), initial_value="gripper")
            self.horizon = gui.add_number("Horizon (steps)", 50, min=1, max=1000, step=1)
            self.threshold = gui.add_slider("Success IoU threshold", min=0.0, max=1.0, step=0.01,
                                            initial_value=0.5)
            self.no_break = gui.add_checkbox("Must not break", False)
            for h in (self.instruction, self.program, self.stage_tool, self.horizon,
                      self.threshold, self.no_break):
                h.on_update(self._guarded(self._action(self._store_stage, redraw=False)))
            gui.add_button("Apply stage").on_click(self._action(self._store_stage, "stage saved"))
            gui.add_button("Check programs").on_click(self._action(self._check_programs))

        with gui.add_folder("6. Task file"):
            self.task_name = gui.add_text("Task name", s.name)
            from jaxvl.tasks import CATEGORIES

            self.category = gui.add_dropdown("Category", list(CATEGORIES),
                                             initial_value=s.category if s.category in CATEGORIES
                                             else CATEGORIES[0])
            self.path = gui.add_text("Task folder", str(self.out_dir))
            gui.add_button("Save task", color="green", icon=viser.Icon.DEVICE_FLOPPY).on_click(
                self._action(self._save, lambda p: f"task saved and validated: {p}"))
            gui.add_button("Load task", icon=viser.Icon.FOLDER_OPEN).on_click(
                self._action(self._load, "task loaded: key frame 0 is open"))
            self.file_md = gui.add_markdown("")

    def _guarded(self, fn):
        """Ignore updates that the page makes itself while showing the session."""

        def run(event=None):
            if not self._syncing:
                fn(event)

        return run

    @staticmethod
    def _materials() -> list[str]:
        from jaxvl.sim import MATERIALS

        return sorted(MATERIALS)

    @staticmethod
    def _tools() -> list[str]:
        from jaxvl.sim import TOOLS

        return sorted(TOOLS)

    # ------------------------------------------------------------------ callbacks

    def _add_object(self) -> str:
        x, z = self.add_xz.value
        return self.session.add_object(
            self.add_shape.value, name=self.add_name.value.strip() or None,
            center=(x, np.nan, z), size=self.add_size.value, color=self.add_color.value,
            material=self.add_material.value)

    def _undo(self) -> None:
        if not self.session.undo():
            raise ValueError("nothing to undo")

    def _select(self) -> None:
        v = self.sel.value
        self.session.select(None if v == "(none)" else v)

    def _move_clicked(self, event) -> None:
        d = float(self.move_step.value)
        table = {"left": (-d, 0, 0), "right": (d, 0, 0), "front": (0, 0, -d), "back": (0, 0, d),
                 "down": (0, -d, 0), "up": (0, d, 0)}
        which = event.target.value
        self._action(lambda: self.session.move(table[which]), f"moved {which}")()

    def _carve_at_top(self) -> None:
        o = self.session.scene.object(self.session.selected or "")
        c = o.x.mean(axis=0)
        c[1] = o.x[:, 1].max()
        self.carve_center.value = tuple(float(v) for v in c)

    def _split(self):
        how = self.split_how.value
        if how == "into connected pieces":
            return self.session.split(components=True)
        return self.session.split(how[-1])

    def _tool_changed(self) -> None:
        v = self.tool.value
        self.session.set_tool(None if v == _NO_TOOL else v)
        self._rebuild_pose_sliders()

    def _rebuild_pose_sliders(self) -> None:
        for h in self._pose_sliders:
            h.remove()
        self._pose_sliders = []
        sc = self.session.scene
        if sc.tool is None:
            return
        spec = self.session.tool_spec()
        labels = _POSE_LABELS.get(spec.layout, [f"q[{i}]" for i in range(spec.pose_dim)])
        with self.pose_folder:
            for i, lab in enumerate(labels[: spec.pose_dim]):
                angle = "roll" in lab or "pitch" in lab or "yaw" in lab
                lo, hi = (-3.2, 3.2) if angle else (0.0, 1.0)
                h = self.server.gui.add_slider(f"Tool {lab}", min=lo, max=hi, step=0.005,
                                               initial_value=float(np.clip(sc.tool_q[i], lo, hi)))
                h.on_update(self._guarded(self._action(self._pose_from_sliders)))
                self._pose_sliders.append(h)

    def _pose_from_sliders(self) -> None:
        self.session.set_tool_pose([h.value for h in self._pose_sliders])

    def _run_tool(self):
        s = self.session
        spec = s.tool_spec()
        a = np.zeros(spec.action_dim)
        a[:3] = self.drive_xyz.value
        if spec.layout == "gripper":
            a[6] = self.drive_grip.value
        elif spec.layout == "pair":
            a[6:9] = self.drive_xyz.value * np.array([-1.0, 1.0, 1.0])
        return s.simulate(int(self.steps.value), action=a)

    def _replay(self) -> None:
        """Show the frames of the last simulation run in the 3D view, then the result."""
        r = self.session.last_report
        if r is None:
            raise ValueError("nothing to replay: run the simulator first")
        ids = self.session.scene.object_ids()
        if r.frames.shape[1] != ids.shape[0]:
            raise ValueError("the scene changed since the last run; run it again")
        size = self._point_size()
        for frame in r.frames[:: max(1, len(r.frames) // 40)]:
            for i, o in enumerate(self.session.scene.objects):
                self.server.scene.add_point_cloud(
                    f"/objects/{i}", points=_view(frame[ids == i]).astype(np.float32),
                    colors=_rgb255(o.color), point_size=size, point_shape="circle",
                    precision="float32")
            time.sleep(0.05)
        self._message(f"replayed {r.steps} steps")

    def _check_stability(self) -> None:
        problems = self.session.check_stability()
        if problems:
            raise SceneError("; ".join(problems))
        self._message("stable: nothing moves when the scene is left alone")

    def _check_programs(self) -> None:
        if self._stage_index() is not None:
            self._store_stage()
        problems = self.session.check_programs()
        if problems:
            raise ValueError("; ".join(problems))
        self._message(f"all {len(self.session.stages)} stage programs pass the DSL checker")

    def _kf_index(self) -> int:
        v = self.kf_pick.value
        if not v.startswith("key frame "):
            raise ValueError("no key frame chosen; save one first")
        return int(v.split()[-1])

    def _stage_index(self) -> int | None:
        v = self.stage_pick.value
        return int(v.split()[-1]) if v.startswith("stage ") else None

    def _load_stage_fields(self) -> None:
        k = self._stage_index()
        if k is None or k >= len(self.session.stages):
            return
        st = self.session.stages[k]
        self._syncing = True
        try:
            self.instruction.value = st.instruction
            self.program.value = st.program
            self.stage_tool.value = st.tool
            self.horizon.value = st.horizon
            self.threshold.value = st.threshold
            self.no_break.value = st.check_no_break
        finally:
            self._syncing = False

    def _store_stage(self) -> None:
        k = self._stage_index()
        if k is None:
            raise ValueError("there is no stage yet: save at least two key frames")
        st = self.session.stages[k]
        fields = {"instruction": self.instruction.value, "tool": self.stage_tool.value,
                  "horizon": int(self.horizon.value), "threshold": float(self.threshold.value),
                  "check_no_break": bool(self.no_break.value)}
        if self.program.value != default_program(st.tool):
            fields["program"] = self.program.value
        new = self.session.set_stage(k, **fields)
        if new.program != self.program.value:
            self._load_stage_fields()

    def _load(self) -> None:
        s = self.session
        s.load(self.path.value.strip())
        self._floor_grid.position = (0.5, 0.5, s.floor)
        self._syncing = True
        try:
            self.task_name.value = s.name
            self.category.value = s.category
        finally:
            self._syncing = False

    def _save(self) -> Path:
        s = self.session
        s.name = self.task_name.value.strip()
        s.category = self.category.value
        if self._stage_index() is not None:
            self._store_stage()
        path = self.session.save(self.path.value.strip() or self.out_dir)
        self.file_md.content = f"Saved to `{path}` (validated by `jaxvl.tasks.load_task`)."
        return path

    # ------------------------------------------------------------------ refresh

    def _update_selected_fields(self) -> None:
        s = self.session
        self._syncing = True
        try:
            if s.selected is not None:
                self.sel_center.value = tuple(round(float(v), 4) for v in s.center_of())
        finally:
            self._syncing = False

    def refresh(self) -> None:
        """Show the session's current state in the 3D view and the panel."""
        s = self.session
        self._draw_objects()
        self._draw_tool()
        self._draw_gizmo()
        self._syncing = True
        try:
            names = s.scene.names
            self.sel.options = ["(none)"] + names
            self.sel.value = s.selected if s.selected is not None else "(none)"
            others = [n for n in names if n != s.selected] or ["(none)"]
            self.merge_with.options = others
            self.objects_md.content = s.describe_objects()
            tool_value = s.scene.tool if s.scene.tool is not None else _NO_TOOL
            if self.tool.value != tool_value:
                self.tool.value = tool_value
                self._rebuild_pose_sliders()
            elif s.scene.tool is not None and self._pose_sliders:
                for h, v in zip(self._pose_sliders, s.scene.tool_q):
                    h.value = float(np.clip(v, h.min, h.max))
            kfs = [f"key frame {k}" for k in range(len(s.keyframes))] or ["(none)"]
            self.kf_pick.options = kfs
            self.kf_pick.value = (f"key frame {s.current_keyframe}"
                                  if s.current_keyframe is not None and s.keyframes else kfs[-1])
            problems = s.keyframe_problems() if s.keyframes else []
            warn = ("\n\n**Note:** " + "; ".join(problems)) if problems else ""
            self.kf_md.content = s.describe_keyframes() + warn
            stages = [f"stage {k}" for k in range(len(s.stages))] or ["(none)"]
            prev = self.stage_pick.value
            self.stage_pick.options = stages
            self.stage_pick.value = prev if prev in stages else stages[-1]
        finally:
            self._syncing = False
        self._load_stage_fields()
        self._update_selected_fields()
        self._update_strip()

    def _update_strip(self) -> None:
        s = self.session
        key = (len(s.keyframes), tuple(id(k) for k in s.keyframes),
               tuple(st.instruction for st in s.stages))
        if getattr(self, "_strip_key", None) == key:
            return
        self._strip_key = key
        if not s.keyframes:
            self.strip.image = _EMPTY_STRIP
            return
        from jaxvl.viz.figures import keyframe_strip

        instr = [st.instruction for st in s.stages]
        self.strip.image = keyframe_strip(s.keyframes, instr, panel_width=240, panel_height=180,
                                          max_per_row=2, floor_y=s.floor)

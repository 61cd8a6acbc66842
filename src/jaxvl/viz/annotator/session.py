"""The annotator's editing logic: one `AnnotatorSession` per person building a task.

The session holds the scene being edited (`scene`), the key frames saved so far
(`keyframes`, copies of earlier scenes), one stage draft per pair of consecutive key
frames (`stages`: instruction, program, tool, horizon, threshold) and the name and
category of the task. Every action of the browser page is one method here, so the
logic is tested without a browser and the viser page (`jaxvl.viz.annotator.app`) only
wires widgets to methods.

Conventions (docs/contracts.md): unit cube, y up, x left -> right, z front -> back;
sizes are full extents; angles in radians (XYZ Euler, R = Rz @ Ry @ Rx). Objects are
built with `jaxvl.scene` builders at the CPU density, resting on the simulator's floor
(y = `cfg.lower`, the top of the wall band) unless a height is given; edits use
`jaxvl.scene.edits`. Physics is `jaxvl.sim` with the session's config (by default
`SimConfig.reduced()`), one jitted env step at a time.

Key frames of one task share their particles (object identities persist), so edits
that add or remove particles (add, delete, carve, merge, split) belong before the first
key frame; `keyframe_problems()` says when the current scene no longer matches key
frame 0. Every edit can be undone (`undo`). Methods raise `SceneError`, `ValueError`
or `TaskFormatError` with a message meant for the person at the page.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from jaxvl.scene import edits
from jaxvl.scene.builders import cube, cylinder, mat, rope, sphere
from jaxvl.scene.core import PALETTE, Scene, SceneError, SceneObject
from jaxvl.scene.shapes import Box, Cylinder, Sphere

SHAPES = ("cube", "sphere", "cylinder", "rope", "mat")
CARVE_SHAPES = ("sphere", "box", "cylinder")
_UNDO_DEPTH = 50


@dataclasses.dataclass
class StageDraft:
    """The editable fields of one stage (see `jaxvl.tasks.Stage`)."""

    instruction: str = ""
    program: str = ""
    tool: str = "gripper"
    horizon: int = 50
    threshold: float = 0.5
    check_no_break: bool = False
    check_split: int | None = None


@dataclasses.dataclass
class SimReport:
    """What a simulation run did.

    Attributes:
        steps: env steps simulated.
        seconds: wall time, compilation included.
        moved: object name -> largest particle displacement over the run.
        errors: simulator error flags raised (empty when the run was clean).
        frames: (steps + 1, n, 3) positions, for previews.
        tool_q: (steps + 1, pose_dim) tool poses, or None without a tool.
    """

    steps: int
    seconds: float
    moved: dict
    errors: list
    frames: np.ndarray
    tool_q: np.ndarray | None

    def summary(self) -> str:
        parts = [f"simulated {self.steps} steps in {self.seconds:.1f} s"]
        if self.moved:
            parts.append(
                "largest motion: "
                + ", ".join(f"{k} {v:.3f}" for k, v in sorted(self.moved.items()))
            )
        if self.errors:
            parts.append("PROBLEMS: " + "; ".join(self.errors))
        return "; ".join(parts)


def copy_scene(scene: Scene) -> Scene:
    """A deep copy (positions and tool pose copied)."""
    return Scene(
        [o.replace(x=o.x.copy()) for o in scene.objects],
        scene.tool,
        None if scene.tool_q is None else np.array(scene.tool_q, np.float32),
    )


def default_program(tool: str) -> str:
    """A minimal program for a stage with `tool`: reach the next key frame's shapes."""
    return (
        "stage(\n"
        f'    sample("{tool}"),\n'
        '    optimize(require(similar("all", goal("all")))),\n'
        ")\n"
    )


def _task_name_at(path: Path) -> str | None:
    """The name in `path/task.json`, or None where there is none (or it does not read)."""
    import json

    try:
        name = json.loads((path / "task.json").read_text(encoding="utf-8")).get("name")
    except (OSError, ValueError, AttributeError):
        return None
    return name if isinstance(name, str) else None


class AnnotatorSession:
    """Editing state and actions of the task annotator.

    Args:
        task: a `jaxvl.tasks.Task` to edit (its key frames, stages, name), or None.
        cfg: the `jaxvl.sim.SimConfig` for physics and the domain (the task's, else
            `SimConfig.reduced()`).
        name: task name for a new task.
        category: task category for a new task (one of `jaxvl.tasks.CATEGORIES`).
        density: particles per unit volume of new objects (builders' CPU preset if None).
    """

    def __init__(self, task=None, *, cfg=None, name: str = "new_task",
                 category: str = "deform", density: float | None = None):
        from jaxvl.sim import SimConfig

        self.density = density
        self.scene = Scene([])
        self.keyframes: list[Scene] = []
        self.stages: list[StageDraft] = []
        self.name = name
        self.category = category
        self.description = ""
        self.selected: str | None = None
        self.current_keyframe: int | None = None
        self.last_report: SimReport | None = None
        self._undo: list[tuple] = []
        self._step_fns: dict = {}
        if task is not None:
            self._adopt(task)
            if cfg is None:
                cfg = task.sim_config()
        self.cfg = cfg if cfg is not None else SimConfig.reduced()

    # ------------------------------------------------------------------ helpers

    @property
    def floor(self) -> float:
        """Height of the simulator's floor (the lowest particle position)."""
        return float(self.cfg.lower)

    @property
    def names(self) -> list[str]:
        return self.scene.names

    def _snapshot(self) -> None:
        self._undo.append((copy_scene(self.scene), self.selected))
        del self._undo[:-_UNDO_DEPTH]

    def _set_scene(self, scene: Scene, selected=...) -> None:
        self.scene = scene
        if selected is not ...:
            self.selected = selected
        if self.selected is not None and self.selected not in scene.names:
            self.selected = None

    def _object(self, name: str | None) -> SceneObject:
        name = self.selected if name is None else name
        if name is None:
            raise SceneError("no object is selected; select one first")
        return self.scene.object(name)

    def _unique_name(self, base: str) -> str:
        if base not in self.scene.names:
            return base
        k = 2
        while f"{base}_{k}" in self.scene.names:
            k += 1
        return f"{base}_{k}"

    def checkpoint(self) -> None:
        """Remember the scene for `undo` (a drag of the gizmo calls it once at its start
        and then edits with `record=False`)."""
        self._snapshot()

    def undo(self) -> bool:
        """Undo the last edit of the scene; False when there is nothing to undo."""
        if not self._undo:
            return False
        scene, selected = self._undo.pop()
        self._set_scene(scene, selected)
        return True

    # ------------------------------------------------------------------ objects

    def add_object(self, shape: str, *, name: str | None = None, center=None, size: float = 0.15,
                   color: str = "red", material: str = "dough") -> str:
        """Add a primitive and select it.

        Args:
            shape: one of `SHAPES` ("cube", "sphere", "cylinder", "rope", "mat").
            name: unique name (default: the shape word, numbered if taken).
            center: (3,) centre; a None height (or no centre: (0.5, ., 0.5)) rests the
                object on the floor.
            size: main extent: cube edge, sphere and cylinder diameter (the cylinder is
                as tall as wide), rope length (radius 0.025), mat width and depth
                (thickness 0.04).
            color: a colour of `PALETTE`.
            material: a preset of `jaxvl.sim.MATERIALS`.

        Returns:
            The new object's name.
        """
        if shape not in SHAPES:
            raise SceneError(f"shape {shape!r} is unknown; expected one of {list(SHAPES)}")
        size = float(size)
        if not np.isfinite(size) or not 0.02 <= size <= 0.8:
            raise SceneError(f"size must lie in [0.02, 0.8], got {size}")
        if color not in PALETTE:
            raise SceneError(f"colour {color!r} is unknown; expected one of {sorted(PALETTE)}")
        name = self._unique_name(shape) if not name else str(name).strip()
        if not name:
            raise SceneError("an object needs a non-empty name")
        if name in self.scene.names:
            raise SceneError(f"an object named {name!r} exists already; pick another name")
        half_height = {"cube": size / 2, "sphere": size / 2, "cylinder": size / 2,
                       "rope": 0.025, "mat": 0.02}[shape]
        c = np.array([0.5, np.nan, 0.5]) if center is None else np.asarray(center, np.float64)
        if c.shape != (3,):
            raise SceneError(f"center must be a 3-vector, got {center!r}")
        if not np.isfinite(c[1]):
            c[1] = self.floor + half_height + 0.004
        kw = {"color": color, "material": material, "density": self.density}
        if shape == "cube":
            obj = cube(name, c, size, **kw)
        elif shape == "sphere":
            obj = sphere(name, c, size / 2, **kw)
        elif shape == "cylinder":
            obj = cylinder(name, c, size / 2, size, **kw)
        elif shape == "rope":
            obj = rope(name, center=c, length=size, radius=0.025, **kw)
        else:
            obj = mat(name, c, size, size, 0.04, **kw)
        self._snapshot()
        self._set_scene(Scene(list(self.scene.objects) + [obj], self.scene.tool,
                              self.scene.tool_q), name)
        return name

    def select(self, name: str | None) -> None:
        """Select an object by name (None clears the selection)."""
        if name is not None:
            self.scene.index(name)
        self.selected = name

    def delete(self, name: str | None = None) -> None:
        """Delete an object (default: the selected one)."""
        o = self._object(name)
        self._snapshot()
        objs = [p for p in self.scene.objects if p.name != o.name]
        self._set_scene(Scene(objs, self.scene.tool, self.scene.tool_q))

    def rename(self, new_name: str, name: str | None = None) -> None:
        """Rename an object (default: the selected one); the selection follows."""
        o = self._object(name)
        new_name = str(new_name).strip()
        self._snapshot()
        self._set_scene(edits.rename(self.scene, new_name, name=o.name),
                        new_name if self.selected == o.name else self.selected)

    def recolor(self, color: str, name: str | None = None) -> None:
        o = self._object(name)
        self._snapshot()
        self._set_scene(edits.recolor(self.scene, color, name=o.name))

    def set_material(self, material: str, name: str | None = None) -> None:
        o = self._object(name)
        self._snapshot()
        self._set_scene(edits.set_material(self.scene, material, name=o.name))

    def center_of(self, name: str | None = None) -> np.ndarray:
        """(3,) centroid of an object (default: the selected one)."""
        return self._object(name).x.astype(np.float64).mean(axis=0)

    def move(self, delta, name: str | None = None) -> None:
        """Translate an object by `delta` (3,)."""
        o = self._object(name)
        self._snapshot()
        self._set_scene(edits.move(self.scene, delta, name=o.name))

    def set_center(self, center, name: str | None = None) -> None:
        """Move an object so that its centroid is at `center` (3,)."""
        c = np.asarray(center, np.float64).reshape(3)
        self.move(c - self.center_of(name), name)

    def rotate(self, rpy, name: str | None = None) -> None:
        """Rotate an object by Euler angles `rpy` (radians) about its centroid."""
        o = self._object(name)
        self._snapshot()
        self._set_scene(edits.rotate(self.scene, rpy, name=o.name))

    def transform(self, rot, center, name: str | None = None, *, record: bool = True) -> None:
        """Rotate an object by `rot` (3, 3) about its centroid and put the centroid at
        `center` (3,): what one drag of the gizmo does (`record=False`: no undo entry)."""
        o = self._object(name)
        R = np.asarray(rot, np.float64).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise SceneError("transform: rot must be a rotation matrix")
        c0 = o.x.astype(np.float64).mean(axis=0)
        c1 = np.asarray(center, np.float64).reshape(3)
        x = (o.x.astype(np.float64) - c0) @ R.T + c1
        if record:
            self._snapshot()
        objs = [p.replace(x=x) if p.name == o.name else p for p in self.scene.objects]
        self._set_scene(Scene(objs, self.scene.tool, self.scene.tool_q))

    def carve(self, shape: str, center, size: float, name: str | None = None,
              rpy=(0.0, 0.0, 0.0)) -> int:
        """Remove an object's particles inside a tool shape; returns how many went.

        Args:
            shape: "sphere" (diameter `size`), "box" (a cube of edge `size`, turned by
                `rpy`) or "cylinder" (vertical, diameter and height `size`).
            center: (3,) centre of the shape.
            size: its extent.
            name: the object (default: the selected one).
        """
        o = self._object(name)
        if shape not in CARVE_SHAPES:
            raise SceneError(f"carve shape {shape!r} is unknown; expected one of "
                             f"{list(CARVE_SHAPES)}")
        try:
            if shape == "sphere":
                solid = Sphere(center, float(size) / 2)
            elif shape == "box":
                solid = Box(center, (float(size),) * 3, rpy)
            else:
                solid = Cylinder(center, float(size) / 2, float(size), "y")
        except ValueError as e:
            raise SceneError(f"carve: {e}") from None
        before = o.n
        new = edits.carve(self.scene, solid, name=o.name)
        self._snapshot()
        self._set_scene(new)
        return before - self.scene.object(o.name).n

    def carve_with_tool(self, name: str | None = None) -> int:
        """Remove an object's particles inside the tool's bodies at the current pose (e.g.
        a knife stroke); returns how many went."""
        from jaxvl.viz.render import tool_bodies

        o = self._object(name)
        spec = self.tool_spec()
        bodies = tool_bodies(spec.name, self.scene.tool_q)

        class _ToolShape:
            @staticmethod
            def sdf(x):
                return np.min([b.sdf(np.asarray(x, np.float64)) for b in bodies], axis=0)

        before = o.n
        new = edits.carve(self.scene, _ToolShape(), name=o.name)
        self._snapshot()
        self._set_scene(new)
        return before - self.scene.object(o.name).n

    def merge(self, other: str, name: str | None = None, new_name: str | None = None) -> str:
        """Merge `other` into an object (default: the selected one); returns its name."""
        o = self._object(name)
        new_name = (new_name or "").strip() or o.name
        if new_name != o.name and new_name != other and new_name in self.scene.names:
            raise SceneError(f"merge: an object named {new_name!r} exists already")
        new = edits.merge(self.scene, o.name, other, name=new_name)
        self._snapshot()
        self._set_scene(new, new_name)
        return new_name

    def split(self, axis: str = "x", name: str | None = None, *,
              components: bool = False) -> tuple[str, str]:
        """Split an object in two by the plane through its centroid normal to `axis`
        ("x", "y" or "z"), or into connected pieces (`components=True`)."""
        o = self._object(name)
        if components:
            new = edits.split(self.scene, name=o.name, components=True,
                              names=(o.name, self._unique_name(o.name + "_part")))
        else:
            normals = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
            if axis not in normals:
                raise SceneError(f"split axis {axis!r} is unknown; expected 'x', 'y' or 'z'")
            c = o.x.astype(np.float64).mean(axis=0)
            new = edits.split(self.scene, name=o.name, plane=(c, normals[axis]),
                              names=(o.name, self._unique_name(o.name + "_part")))
        self._snapshot()
        self._set_scene(new)
        i = new.index(o.name)
        return new.objects[i].name, new.objects[i + 1].name

    # ------------------------------------------------------------------ tool

    def set_tool(self, tool: str | None, q=None) -> None:
        """Choose the scene's tool (None removes it); the pose defaults to the tool's
        default pose."""
        self._snapshot()
        if tool is None or tool == "":
            self._set_scene(Scene(self.scene.objects, None, None))
            return
        from jaxvl.sim import get_tool

        spec = get_tool(tool)
        q = np.asarray(spec.default_pose if q is None else q, np.float32).reshape(-1)
        if q.shape[0] != spec.pose_dim:
            raise ValueError(f"tool {spec.name!r} needs a {spec.pose_dim}-vector pose, got "
                             f"{q.shape[0]} values")
        self._set_scene(Scene(self.scene.objects, spec.name, q))

    def tool_spec(self):
        """The `jaxvl.sim.ToolSpec` of the scene's tool (ValueError without one)."""
        from jaxvl.sim import get_tool

        if self.scene.tool is None:
            raise ValueError("the scene has no tool; pick one first")
        return get_tool(self.scene.tool)

    def set_tool_pose(self, q) -> None:
        """Place the tool at pose `q` (pose_dim,)."""
        spec = self.tool_spec()
        q = np.asarray(q, np.float32).reshape(-1)
        if q.shape[0] != spec.pose_dim or not np.all(np.isfinite(q)):
            raise ValueError(f"tool {spec.name!r} needs a finite {spec.pose_dim}-vector pose")
        self._snapshot()
        self._set_scene(Scene(self.scene.objects, spec.name, q))

    def nudge_tool(self, action, steps: int = 1) -> None:
        """Move the tool kinematically (no physics) by `steps` actions: q += scale * a."""
        spec = self.tool_spec()
        a = np.asarray(action, np.float64).reshape(-1)
        if a.shape[0] != spec.action_dim:
            raise ValueError(f"tool {spec.name!r} takes {spec.action_dim}-vector actions")
        q = np.asarray(self.scene.tool_q, np.float64) + int(steps) * np.asarray(
            spec.action_scale) * a
        if spec.min_gap is not None:  # the fingers stop where they touch, as in the simulator
            q[6] = max(q[6], spec.min_gap)
        self.set_tool_pose(q)

    # ------------------------------------------------------------------ physics

    def _stepper(self, spec):
        import jax

        from jaxvl.sim import step

        key = (self.cfg, spec)
        if key not in self._step_fns:
            cfg = self.cfg

            def one(mat, state, action, push_mask, push_v):
                v = state.v + push_mask[:, None] * (push_v[None, :] - state.v)
                return step(cfg, spec, mat, state.replace(v=v), action)

            self._step_fns[key] = jax.jit(one)
        return self._step_fns[key]

    def simulate(self, steps: int = 10, action=None, *, push=None,
                 push_object: str | None = None) -> SimReport:
        """Run the simulator from the current scene and keep the result.

        Args:
            steps: env steps (1 to 400).
            action: (action_dim,) constant tool action in [-1, 1] (zeros if None).
            push: (3,) 'magic force': the object `push_object` (default: the selected
                one) is dragged by this displacement over the run (its particles'
                velocity is held at push / (steps * env_dt) during the run).
            push_object: the object to push.

        Returns:
            A `SimReport`; the scene takes the final positions (and tool pose) unless
            the simulator flagged an error, in which case the scene is left unchanged.
        """
        import jax.numpy as jnp

        from jaxvl.scene.validate import parked_tool_pose
        from jaxvl.sim import describe_error, get_tool, init_state

        steps = int(steps)
        if not 1 <= steps <= 400:
            raise ValueError(f"steps must lie in [1, 400], got {steps}")
        if not self.scene.objects:
            raise SceneError("the scene is empty; add an object first")
        x0 = self.scene.positions()
        if self.scene.tool is not None:
            spec = get_tool(self.scene.tool)
            q0 = np.asarray(self.scene.tool_q if self.scene.tool_q is not None
                            else spec.default_pose, np.float32)
        else:
            # No tool: a pusher parked far from every object stands in (the simulator
            # always has one).
            spec = get_tool("pusher")
            q0 = parked_tool_pose(spec, x0, self.cfg)
        a = np.zeros(spec.action_dim, np.float32) if action is None else np.asarray(
            action, np.float32).reshape(-1)
        if a.shape[0] != spec.action_dim or not np.all(np.isfinite(a)):
            raise ValueError(f"tool {spec.name!r} takes finite {spec.action_dim}-vector actions")
        a = np.clip(a, -1.0, 1.0)
        mask = np.zeros(x0.shape[0], np.float32)
        push_v = np.zeros(3, np.float32)
        if push is not None:
            p = np.asarray(push, np.float64).reshape(3)
            if not np.all(np.isfinite(p)):
                raise ValueError("push must be a finite 3-vector")
            target = self._object(push_object)
            mask[self.scene.object_ids() == self.scene.index(target.name)] = 1.0
            push_v = (p / (steps * self.cfg.env_dt)).astype(np.float32)
        fn = self._stepper(spec)
        mats = self.scene.materials()
        state = init_state(jnp.asarray(x0), spec, jnp.asarray(q0))
        t0 = time.time()
        frames, qs = [x0], [np.asarray(q0)]
        jm, jv, ja = jnp.asarray(mask), jnp.asarray(push_v), jnp.asarray(a)
        for _ in range(steps):
            state = fn(mats, state, ja, jm, jv)
            frames.append(np.asarray(state.x))
            qs.append(np.asarray(state.tool_q))
        err = int(state.error)
        seconds = time.time() - t0
        frames = np.stack(frames)
        disp = np.linalg.norm(frames - frames[:1], axis=2).max(axis=0)
        ids = self.scene.object_ids()
        moved = {o.name: float(disp[ids == i].max()) for i, o in enumerate(self.scene.objects)}
        errors = describe_error(err) if err else []
        report = SimReport(steps, seconds, moved, errors, frames,
                           np.stack(qs) if self.scene.tool is not None else None)
        if not errors:
            self._snapshot()
            new = self.scene.with_positions(frames[-1])
            if self.scene.tool is not None:
                new = Scene(new.objects, self.scene.tool, qs[-1].astype(np.float32))
            self._set_scene(new)
        self.last_report = report
        return report

    def save_last_run(self, path, view: str = "iso") -> Path:
        """Write the last simulation run as an animation (.gif, or .mp4 with
        imageio-ffmpeg); returns the path written."""
        from jaxvl.viz.video import save_trajectory

        r = self.last_report
        if r is None:
            raise ValueError("nothing to save: run the simulator first")
        if r.frames.shape[1] != self.scene.n:
            raise ValueError("the scene changed since the last run; run it again")
        return save_trajectory(r.frames, self.scene.colors(), path, view=view,
                               tool=self.scene.tool if r.tool_q is not None else None,
                               tool_q=r.tool_q, every=max(1, r.steps // 40), floor_y=self.floor)

    def check_stability(self, steps: int = 20, tol: float | None = None) -> list[str]:
        """Problems of the current scene: outside the domain, overlapping objects, or
        objects that move when left alone for `steps` env steps (the scene is kept)."""
        from jaxvl.scene.validate import check_domain, check_overlap, check_rest

        if not self.scene.objects:
            return ["the scene is empty"]
        problems = check_domain(self.scene, self.cfg) + check_overlap(self.scene)
        if problems:
            return problems
        return check_rest(self.scene, self.cfg, steps=int(steps), tol=tol)

    # ------------------------------------------------------------------ key frames

    def keyframe_problems(self, scene: Scene | None = None) -> list[str]:
        """Why `scene` (default: the current one) cannot join the saved key frames."""
        scene = self.scene if scene is None else scene
        if not self.keyframes:
            return [] if scene.objects else ["the scene is empty; add an object first"]
        ref = self.keyframes[0]
        problems = []
        if scene.names != ref.names:
            problems.append(f"the objects {scene.names} differ from key frame 0's {ref.names}; "
                            "every key frame must hold the same objects")
            return problems
        for a, b in zip(scene.objects, ref.objects):
            if a.n != b.n:
                problems.append(f"object {a.name!r} has {a.n} particles here and {b.n} in key "
                                "frame 0 (add/carve/merge/split only before the first key frame)")
            if (a.color, a.shape, a.material) != (b.color, b.shape, b.material):
                problems.append(f"object {a.name!r} changed colour, shape or material since "
                                "key frame 0")
        return problems

    def save_keyframe(self) -> int:
        """Append the current scene as a key frame; returns its index."""
        problems = self.keyframe_problems()
        if problems:
            raise SceneError("cannot save this key frame: " + "; ".join(problems))
        self.keyframes.append(copy_scene(self.scene))
        if len(self.keyframes) >= 2:
            prev_tool = self.stages[-1].tool if self.stages else None
            tool = self.scene.tool or prev_tool or "gripper"
            self.stages.append(StageDraft(tool=tool, program=default_program(tool)))
        self.current_keyframe = len(self.keyframes) - 1
        return self.current_keyframe

    def replace_keyframe(self, index: int) -> None:
        """Overwrite key frame `index` with the current scene."""
        index = self._kf_index(index)
        others = [k for k in range(len(self.keyframes)) if k != index]
        if others:
            saved = self.keyframes
            self.keyframes = [saved[k] for k in others]
            try:
                problems = self.keyframe_problems()
            finally:
                self.keyframes = saved
            if problems:
                raise SceneError("cannot replace this key frame: " + "; ".join(problems))
        self.keyframes[index] = copy_scene(self.scene)
        self.current_keyframe = index

    def open_keyframe(self, index: int) -> None:
        """Make a copy of key frame `index` the scene being edited."""
        index = self._kf_index(index)
        self._snapshot()
        self._set_scene(copy_scene(self.keyframes[index]))
        self.current_keyframe = index

    def delete_keyframe(self, index: int) -> None:
        """Delete key frame `index` and the stage that led to it (or left it, for 0)."""
        index = self._kf_index(index)
        del self.keyframes[index]
        if self.stages:
            del self.stages[max(index - 1, 0)]
        self.current_keyframe = None

    def _kf_index(self, index) -> int:
        i = int(index)
        if not 0 <= i < len(self.keyframes):
            raise ValueError(f"key frame {index} does not exist; there are {len(self.keyframes)}")
        return i

    # ------------------------------------------------------------------ stages

    def set_stage(self, index: int, **fields) -> StageDraft:
        """Edit stage `index` (instruction, program, tool, horizon, threshold,
        check_no_break, check_split). A default program not edited yet follows a change
        of tool."""
        i = int(index)
        if not 0 <= i < len(self.stages):
            raise ValueError(f"stage {index} does not exist; there are {len(self.stages)} "
                             "(save at least two key frames to get a stage)")
        allowed = {f.name for f in dataclasses.fields(StageDraft)}
        bad = sorted(set(fields) - allowed)
        if bad:
            raise ValueError(f"unknown stage fields {bad}; expected some of {sorted(allowed)}")
        st = self.stages[i]
        if "tool" in fields:
            from jaxvl.sim import get_tool

            fields["tool"] = get_tool(fields["tool"]).name
            # An untouched default program follows the stage's tool.
            if "program" not in fields and st.program == default_program(st.tool):
                fields["program"] = default_program(fields["tool"])
        if "horizon" in fields:
            h = fields["horizon"]  # a number box may give 30.0; 5.7 steps is no horizon
            if isinstance(h, bool) or not isinstance(h, (int, float)) or h != int(h) or h < 1:
                raise ValueError(f"horizon must be a whole number of env steps >= 1, got "
                                 f"{h!r}")
            fields["horizon"] = int(h)
        if "threshold" in fields:
            t = float(fields["threshold"])
            if not 0.0 <= t <= 1.0:
                raise ValueError(f"threshold must lie in [0, 1], got {t}")
            fields["threshold"] = t
        if "check_no_break" in fields and not isinstance(fields["check_no_break"], bool):
            raise ValueError(f"check_no_break must be True or False, got "
                             f"{fields['check_no_break']!r}")  # "no" is truthy
        if "check_split" in fields and fields["check_split"] is not None:
            n = fields["check_split"]
            if isinstance(n, bool) or not isinstance(n, (int, float)) or n != int(n) or n < 2:
                raise ValueError(f"check_split must be a number of pieces >= 2, or None, got "
                                 f"{n!r}")
            fields["check_split"] = int(n)
        self.stages[i] = dataclasses.replace(st, **fields)
        return self.stages[i]

    # ------------------------------------------------------------------ task files

    def to_task(self):
        """The `jaxvl.tasks.Task` of the saved key frames and stages."""
        from jaxvl.tasks import CATEGORIES, Stage, Task, sim_dict

        if len(self.keyframes) < 2:
            raise ValueError(f"a task needs at least two key frames; {len(self.keyframes)} saved")
        if self.category not in CATEGORIES:
            raise ValueError(f"category {self.category!r} is unknown; expected one of "
                             f"{list(CATEGORIES)}")
        if not str(self.name).strip():
            raise ValueError("the task needs a name")
        for k, st in enumerate(self.stages):
            if not st.instruction.strip():
                raise ValueError(f"stage {k} needs an instruction (what should happen from key "
                                 f"frame {k} to key frame {k + 1})")
            if not st.program.strip():
                raise ValueError(f"stage {k} needs a program")
        stages = [Stage(s.instruction.strip(), s.program, s.tool, s.horizon, s.threshold,
                        s.check_no_break, s.check_split) for s in self.stages]
        return Task(str(self.name).strip(), self.category, [copy_scene(k) for k in self.keyframes],
                    stages, sim_dict(self.cfg), self.description)

    def check_programs(self) -> list[str]:
        """Problems the DSL checker finds in the stage programs, against the key frames
        they join (names, types, structure; a tool other than the stage's); empty if all
        pass."""
        from jaxvl import dsl
        from jaxvl.sim import get_tool

        problems = []
        for k, st in enumerate(self.stages):
            if k + 1 >= len(self.keyframes):
                break
            try:
                checked = dsl.check(dsl.parse(st.program), self.keyframes[k], self.keyframes[k + 1])
            except dsl.DSLError as e:
                problems.append(f"stage {k} program: {e}")
                continue
            tools = {get_tool(cs.tool).name for cs in checked.stages}
            if tools and get_tool(st.tool).name not in tools:
                problems.append(f"stage {k}: the program samples {sorted(tools)} but the stage's "
                                f"tool is {st.tool!r}")
        return problems

    def save(self, path) -> Path:
        """Validate (task format and stage programs) and write the task to directory
        `path` in the jaxvl task format."""
        from jaxvl.tasks import load_task, save_task

        task = self.to_task()
        problems = self.check_programs()
        if problems:
            raise ValueError("not saved: " + "; ".join(problems))
        other = _task_name_at(Path(path))
        if other is not None and other != task.name:
            # the folder box kept tasks/<first name>: the next task would replace this one
            raise ValueError(f"not saved: {path} holds the task {other!r}, and saving "
                             f"{task.name!r} there would replace it; choose another folder "
                             f"(or give this task that name)")
        out = save_task(task, path)
        load_task(out)
        return out

    def load(self, path) -> None:
        """Replace the session's content with the task in directory `path`."""
        from jaxvl.tasks import load_task

        task = load_task(path)
        self._adopt(task)
        self.cfg = task.sim_config()

    def _adopt(self, task) -> None:
        self.keyframes = [copy_scene(k) for k in task.keyframes]
        self.stages = [StageDraft(s.instruction, s.program, s.tool, s.horizon, s.threshold,
                                  s.check_no_break, s.check_split) for s in task.stages]
        self.name, self.category = task.name, task.category
        self.description = getattr(task, "description", "")
        self.scene = copy_scene(self.keyframes[0])
        self.current_keyframe = 0
        self.selected = None
        self._undo = []

    # ------------------------------------------------------------------ text

    def describe_objects(self) -> str:
        """A Markdown table of the scene's objects (name, shape, colour, material, n, centre)."""
        if not self.scene.objects:
            return "*No objects yet: add one in **1. Add an object**.*"
        rows = ["| | name | shape | colour | material | particles | centre (x, y, z) |",
                "|---|---|---|---|---|---|---|"]
        for o in self.scene.objects:
            c = o.x.mean(axis=0)
            mark = "**>**" if o.name == self.selected else ""
            rows.append(f"| {mark} | {o.name} | {o.shape} | {o.color} | {o.material} | {o.n} | "
                        f"{c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f} |")
        return "\n".join(rows)

    def describe_keyframes(self) -> str:
        """A Markdown list of the key frames and stages."""
        if not self.keyframes:
            return "*No key frames yet. Build the start scene, then **Save as new key frame**.*"
        lines = []
        for k, kf in enumerate(self.keyframes):
            here = " (open)" if k == self.current_keyframe else ""
            tool = f", tool {kf.tool}" if kf.tool else ""
            n_obj = len(kf.objects)
            lines.append(f"- **key frame {k}**{here}: {n_obj} object{'s' if n_obj != 1 else ''}, "
                         f"{kf.n} particles{tool}")
            if k < len(self.stages):
                st = self.stages[k]
                text = st.instruction.strip() or "*(instruction missing)*"
                lines.append(f"  - stage {k} ({st.tool}, {st.horizon} steps): {text}")
        return "\n".join(lines)

"""Tiny hand-made scenes and trajectories shared by the DSL tests (no tests here)."""

import numpy as np

from jaxvl.scene import Scene, SceneObject


def blob(centre, half=0.02, n=8, seed=0):
    """n points on the corners (and more) of a small box around `centre`, reproducible."""
    rng = np.random.default_rng(seed)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    extra = rng.uniform(-1, 1, (max(n - 8, 0), 3))
    pts = np.concatenate([corners, extra])[:n]
    return (np.asarray(centre, np.float64) + half * pts).astype(np.float32)


def obj(name, color, shape, centre, n=8, half=0.02, seed=0):
    return SceneObject(name, color, shape, "dough", blob(centre, half, n, seed))


def scene(*objects):
    return Scene(list(objects))


def shifted(sc, d):
    """The same objects moved by d (a stand-in for the next key frame)."""
    d = np.asarray(d, np.float32)
    return Scene([o.replace(x=o.x + d) for o in sc.objects])


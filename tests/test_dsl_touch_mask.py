"""CompiledStage.touch_mask: the objects the objective's touch() names (for the sampler)."""

import numpy as np

from jaxvl.dsl import compile_program
from jaxvl.scene import Scene
from jaxvl.scene.builders import cube


def scene():
    a = cube("a", (0.3, 0.2, 0.5), 0.1, color="red", density=2e4)
    b = cube("b", (0.7, 0.2, 0.5), 0.1, color="blue", density=2e4)
    return Scene([a, b])


def test_touch_mask_is_the_touched_object():
    s = scene()
    prog = compile_program("stage(sample('pusher'), optimize(keep(touch('b')), "
                           "require(similar('b', goal('b')))))", s, s)
    m = prog.stages[0].touch_mask
    np.testing.assert_array_equal(m, s.object_ids() == 1)


def test_no_touch_no_mask():
    s = scene()
    prog = compile_program("stage(sample('pusher'), optimize(require(similar('a', goal('a')))))",
                           s, s)
    assert prog.stages[0].touch_mask is None

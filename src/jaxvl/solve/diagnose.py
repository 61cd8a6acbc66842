"""Is the gradient at a point a usable descent direction, and for how far?

A stage's loss is a sum of hinges (relu) of the rollout, so the adjoint gradient can be
exact and still useless beyond a tiny step: at a kink, the loss falls along -g for a
distance shorter than any step the optimiser takes. `descent_profile` measures that: the
adjoint's directional derivative along the normalised -gradient, the central differences
of the loss along it at several widths (they agree with the adjoint where the loss is
smooth on that scale), the loss along that line, and the loss after the step Adam takes
from fresh moments, lr * sign(g).

`benchmarks/descent_check.py` runs it at a stored result's best actions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

ScalarLoss = Callable[[jax.Array], jax.Array]


def descent_profile(
    loss: ScalarLoss,
    x,
    widths: Sequence[float] = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4),
    steps: Sequence[float] = (1e-4, 1e-3, 3e-3, 1e-2, 3e-2),
    sign_lrs: Sequence[float] = (0.00125, 0.005, 0.02),
    box: tuple[float, float] | None = (-1.0, 1.0),
) -> dict:
    """The loss around x along the normalised negative gradient.

    Args:
        loss: x -> scalar loss (jit-able).
        x: the point (any shape).
        widths: half-widths h of the central differences (L(x + h u) - L(x - h u)) / 2h.
        steps: distances t at which L(x + t u) is evaluated.
        sign_lrs: step sizes of the sign steps x - lr sign(g).
        box: clip every evaluated point into [lo, hi] (the actions' box), or None.
    Returns:
        A dict of plain floats: loss, grad_norm, directional (the adjoint's derivative
        along u = -g/|g|, i.e. -|g|), central {h: difference}, line {t: loss},
        sign_step {lr: loss}, and sign_step_norm {lr: |lr sign(g)|}.
    """
    x = jnp.asarray(x, jnp.float32)
    f = jax.jit(loss)
    l0, g = jax.jit(jax.value_and_grad(loss))(x)
    gn = jnp.linalg.norm(g)
    if not bool(jnp.isfinite(gn)) or float(gn) == 0.0:
        raise ValueError(f"the gradient at the point is {float(gn)}: no direction to profile")
    u = -g / gn
    clip = (lambda y: jnp.clip(y, *box)) if box is not None else (lambda y: y)

    def at(y):
        return float(f(clip(y)))

    return {
        "loss": float(l0),
        "grad_norm": float(gn),
        "directional": float(jnp.vdot(g, u)),
        "central": {float(h): (at(x + h * u) - at(x - h * u)) / (2 * h) for h in widths},
        "line": {float(t): at(x + t * u) for t in steps},
        "sign_step": {float(lr): at(x - lr * jnp.sign(g)) for lr in sign_lrs},
        "sign_step_norm": {float(lr): float(lr * np.sqrt(np.count_nonzero(np.asarray(g))))
                           for lr in sign_lrs},
    }


__all__ = ["descent_profile"]

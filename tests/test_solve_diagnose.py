"""descent_profile: agrees with the adjoint where the loss is smooth, shows a kink where not."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl.solve.diagnose import descent_profile

T = jnp.asarray(np.linspace(-0.5, 0.5, 12).reshape(4, 3), jnp.float32)


def test_smooth_loss_central_differences_match_the_adjoint():
    def quad(a):
        return jnp.sum((a - T) ** 2)

    p = descent_profile(quad, jnp.zeros((4, 3)), box=None)
    g = 2.0 * np.asarray(-T)  # the gradient at 0
    assert p["grad_norm"] == pytest.approx(np.linalg.norm(g), rel=1e-6)
    assert p["directional"] == pytest.approx(-p["grad_norm"], rel=1e-6)
    # On a quadratic the central difference is exact up to the float32 rounding of the two
    # losses: a sum of 12 terms near 1 is off by at most about 12 half-ulps (7e-7) each,
    # so the difference quotient by up to 1.4e-6 / 2h (7e-3 at h = 1e-4, measured 7e-4).
    for h, d in p["central"].items():
        assert d == pytest.approx(p["directional"], abs=1.5e-6 / h), h
    # The loss falls along -g for every step profiled (all far below the minimum's 0.7).
    assert all(v < p["loss"] for v in p["line"].values())


def test_a_kink_shows_as_a_disagreement_beyond_its_width():
    # Along the gradient the loss falls for 1e-3 and then rises steeply: a hinge 1e-3 past
    # the point, like a program's keep term that has just been met.
    def kinked(a):
        s = jnp.sum(a)
        return -s + 50.0 * jnp.maximum(s - 1e-3 * jnp.sqrt(12.0), 0.0)

    p = descent_profile(kinked, jnp.zeros((4, 3)), box=None)
    assert p["directional"] == pytest.approx(-np.sqrt(12.0), rel=1e-5)
    assert p["central"][1e-4] == pytest.approx(p["directional"], rel=1e-2)  # inside the kink
    assert p["central"][1e-2] > 0  # across it the loss rises: the adjoint no longer predicts it
    assert p["line"][1e-4] < p["loss"] < p["line"][1e-2]
    # Adam's fresh sign step of 0.005 per coordinate has norm 0.005 sqrt(12) = 0.017.
    assert p["sign_step_norm"][0.005] == pytest.approx(0.005 * np.sqrt(12.0))
    assert p["sign_step"][0.005] > p["loss"]


def test_a_flat_point_is_a_clear_error():
    with pytest.raises(ValueError, match="gradient at the point is 0"):
        descent_profile(lambda a: jnp.sum(a * 0.0), jnp.zeros(3))

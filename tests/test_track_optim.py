"""Gauss-Newton / conjugate-gradient solvers of the online classifier (docs/design.md §5.2)."""
from __future__ import annotations

import pytest
import torch

from comet_tracker.track.optim import (
    CGState,
    autograd_normal_equations,
    conjugate_gradient,
    gauss_newton_cg,
    tadd,
    tdot,
    tscale,
)


def spd(n: int, seed: int = 0, cond: float = 50.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=torch.float64))
    eig = torch.logspace(0, torch.log10(torch.tensor(cond)).item(), n, dtype=torch.float64)
    return q @ torch.diag(eig) @ q.T


@pytest.mark.parametrize("fletcher_reeves", [True, False])
@pytest.mark.parametrize("standard_alpha", [True, False])
def test_cg_solves_spd_system_in_n_iterations(fletcher_reeves, standard_alpha):
    A = spd(6)
    b = torch.arange(1.0, 7.0, dtype=torch.float64)
    (x,) = conjugate_gradient(lambda v: (A @ v[0],), (b,), 6, fletcher_reeves=fletcher_reeves, standard_alpha=standard_alpha)
    torch.testing.assert_close(A @ x, b, rtol=1e-8, atol=1e-8)


def test_preconditioned_cg_converges_faster_on_a_badly_scaled_system():
    d = torch.tensor([1.0, 1e3, 1e-2, 50.0, 7.0], dtype=torch.float64)
    A = torch.diag(d) + 1e-3 * spd(5, 1)
    b = torch.ones(5, dtype=torch.float64)
    exact = torch.linalg.solve(A, b)
    (plain,) = conjugate_gradient(lambda v: (A @ v[0],), (b,), 2)
    (pre,) = conjugate_gradient(lambda v: (A @ v[0],), (b,), 2, precondition=lambda r: (r[0] / d,))
    assert (pre - exact).norm() < 0.01 * (plain - exact).norm()


def test_tuple_variables_and_custom_inner_product():
    A1, A2 = spd(3, 2), spd(4, 3)
    b = (torch.ones(3, dtype=torch.float64), torch.arange(4.0, dtype=torch.float64))
    x = conjugate_gradient(lambda v: (A1 @ v[0], A2 @ v[1]), b, 7)
    torch.testing.assert_close(A1 @ x[0], b[0])
    torch.testing.assert_close(A2 @ x[1], b[1])


def test_zero_rhs_stops_immediately():
    A = spd(4)
    calls = []

    def op(v):
        calls.append(1)
        return (A @ v[0],)

    (x,) = conjugate_gradient(op, (torch.zeros(4, dtype=torch.float64),), 10)
    assert calls == [] and bool((x == 0).all())


def test_direction_state_is_reset_or_carried_with_forgetting():
    A = spd(8, 4, cond=1e3)
    b = torch.linspace(-1, 1, 8, dtype=torch.float64)
    op = lambda v: (A @ v[0],)  # noqa: E731
    fresh = conjugate_gradient(op, (b,), 2)[0]
    state = CGState()
    conjugate_gradient(op, (b,), 2, state=state, fletcher_reeves=False)
    assert state.p is not None
    reset = conjugate_gradient(op, (b,), 2, state=state, forget_factor=0.0)[0]
    torch.testing.assert_close(reset, fresh)
    state2 = CGState()
    conjugate_gradient(op, (b,), 2, state=state2)
    carried = conjugate_gradient(op, (b,), 2, state=state2, forget_factor=0.5)[0]
    assert not torch.allclose(carried, fresh)


def test_autograd_normal_equations_match_explicit_jacobian():
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 7, dtype=torch.float64)
    w0 = torch.randn(2, 3, generator=g, dtype=torch.float64)
    v0 = torch.randn(3, generator=g, dtype=torch.float64)

    def residual(x):
        w, v = x
        return torch.cat([torch.tanh(w.sum(0)[:, None] * t[None] + v[:, None]).flatten(), 0.3 * w.flatten()])

    b, A = autograd_normal_equations(residual, (w0, v0))

    def flat(z):
        return residual((z[:6].reshape(2, 3), z[6:]))

    z0 = torch.cat([w0.flatten(), v0])
    J = torch.autograd.functional.jacobian(flat, z0)
    r0 = flat(z0)
    torch.testing.assert_close(torch.cat([b[0].flatten(), b[1]]), -(J.T @ r0))
    dv = (torch.randn(2, 3, generator=g, dtype=torch.float64), torch.randn(3, generator=g, dtype=torch.float64))
    Av = A(dv)
    torch.testing.assert_close(torch.cat([Av[0].flatten(), Av[1]]), J.T @ J @ torch.cat([dv[0].flatten(), dv[1]]))


def test_gauss_newton_fits_a_nonlinear_model():
    t = torch.linspace(0, 2, 40, dtype=torch.float64)
    y = 1.7 * torch.exp(-0.8 * t) + 0.2

    def residual(x):
        a, k, c = x
        return a * torch.exp(-k * t) + c - y

    x0 = tuple(torch.tensor(v, dtype=torch.float64) for v in (1.4, 0.6, 0.3))  # within GN's basin
    loss0 = float((residual(x0) ** 2).sum())
    a, k, c = gauss_newton_cg(residual, x0, num_cg_iter=3, num_gn_iter=8)
    assert float((residual((a, k, c)) ** 2).sum()) < 1e-10 * max(loss0, 1.0)
    assert float(a) == pytest.approx(1.7, abs=1e-4) and float(k) == pytest.approx(0.8, abs=1e-4)


def test_tensor_tuple_helpers():
    a = (torch.ones(2), torch.full((3,), 2.0))
    b = (torch.full((2,), 3.0), torch.ones(3))
    assert float(tdot(a, b)) == pytest.approx(12.0)
    assert [t.tolist() for t in tadd(a, b, 2.0)] == [[7.0, 7.0], [4.0, 4.0, 4.0]]
    assert [t.tolist() for t in tscale(a, 0.5)] == [[0.5, 0.5], [1.0, 1.0, 1.0]]
    with pytest.raises(ValueError):
        tdot((), ())

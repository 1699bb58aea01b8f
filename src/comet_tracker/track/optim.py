"""Gauss-Newton and conjugate-gradient solvers of ATOM's online classifier (docs/design.md §5.2).

ATOM fits its classifier by non-linear least squares: minimise ``||r(x)||^2`` for a residual vector
``r``. Each Gauss-Newton step linearises ``r`` at the current ``x`` and solves the normal equations
``J^T J dx = -J^T r`` approximately with a few (preconditioned) conjugate-gradient iterations.

Variables are tuples of tensors (the filter, or the filter and the projection matrix), and every
vector-space operation below works on such tuples. The normal-equation product ``J^T J v`` comes
from autograd:

* :func:`autograd_normal_equations` is the generic route (pytracking's): build ``J^T g`` with a
  graph for a dummy vector ``g``, then ``J v`` is the gradient of ``<J^T g, v>`` with respect to
  ``g`` (``J^T g`` is linear in ``g``), and ``J^T (J v)`` one more backward pass. Used for frame 1's
  joint filter + projection problem.
* Problems with more structure can supply their own ``(b, A)`` (the classifier's filter-only
  problem applies its linear part directly and takes its adjoint from autograd, see ``classifier.py``).

:func:`conjugate_gradient` is pytracking's ``run_CG``: Fletcher-Reeves or Polak-Ribiere ``beta``
clamped at 0, the standard or the alternative step ``alpha``, an optional preconditioner and inner
product, and a state that can carry the search direction over to the next call with a forgetting
factor (``CG_forgetting_rate``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import torch
from torch import Tensor

__all__ = [
    "Vars",
    "tdot",
    "tadd",
    "tscale",
    "CGState",
    "conjugate_gradient",
    "autograd_normal_equations",
    "gauss_newton_cg",
]

Vars = tuple[Tensor, ...]
Operator = Callable[[Vars], Vars]


def tdot(a: Sequence[Tensor], b: Sequence[Tensor]) -> Tensor:
    """Inner product of two tensor tuples: the sum of all elementwise products (a 0-d tensor)."""
    total = None
    for x, y in zip(a, b):
        v = (x * y).sum()
        total = v if total is None else total + v
    if total is None:
        raise ValueError("tdot: empty variable tuple")
    return total


def tadd(a: Sequence[Tensor], b: Sequence[Tensor], alpha: float | Tensor = 1.0) -> Vars:
    """``a + alpha * b`` for tensor tuples."""
    return tuple(x + alpha * y for x, y in zip(a, b))


def tscale(a: Sequence[Tensor], alpha: float | Tensor) -> Vars:
    """``alpha * a`` for a tensor tuple."""
    return tuple(alpha * x for x in a)


@dataclass
class CGState:
    """Search direction and residual statistics that survive between CG runs (forgetting factor > 0)."""

    p: Optional[Vars] = None
    rho: Optional[Tensor] = None
    r_prev: Optional[Vars] = None

    def reset(self) -> None:
        self.p = None
        self.rho = None
        self.r_prev = None


def conjugate_gradient(
    A: Operator,
    b: Vars,
    num_iter: int,
    *,
    precondition: Optional[Operator] = None,
    ip: Callable[[Vars, Vars], Tensor] = tdot,
    fletcher_reeves: bool = True,
    standard_alpha: bool = True,
    state: Optional[CGState] = None,
    forget_factor: float = 0.0,
) -> Vars:
    """Approximately solve ``A x = b`` from ``x = 0`` with ``num_iter`` (preconditioned) CG iterations.

    ``beta`` is Fletcher-Reeves ``rho/rho_prev`` or Polak-Ribiere ``(rho - <r_prev, z>)/rho_prev``,
    clamped at 0; ``alpha`` is ``rho/<p, Ap>`` (``standard_alpha``) or ``<p, r>/<p, Ap>``.
    With ``forget_factor == 0`` the direction state is reset first (ATOM); otherwise ``state`` keeps
    the previous direction and its ``rho`` is divided by ``forget_factor``. Stops early when ``rho``
    or ``<p, Ap>`` vanishes (an exact solution, or a zero right-hand side). Returns ``x``.
    """
    if state is None:
        state = CGState()
    if forget_factor == 0.0:
        state.reset()
    elif state.p is not None and state.rho is not None:
        state.rho = state.rho / forget_factor
    r = tuple(t.clone() for t in b)
    x: Optional[Vars] = None
    for it in range(num_iter):
        z = precondition(r) if precondition is not None else r
        rho_prev = state.rho
        rho = ip(r, z)
        if not bool(torch.isfinite(rho)) or float(rho.abs()) <= 0.0:
            state.rho = rho_prev
            break
        state.rho = rho
        if state.p is None or rho_prev is None:
            p = tuple(t.clone() for t in z)
        else:
            if fletcher_reeves:
                beta = rho / rho_prev
            else:
                beta = (rho - ip(state.r_prev, z)) / rho_prev  # type: ignore[arg-type]
            beta = beta.clamp(min=0.0)
            p = tadd(z, state.p, beta)
        q = A(p)
        pq = ip(p, q)
        if not bool(torch.isfinite(pq)) or float(pq.abs()) <= 0.0:
            break
        alpha = (rho if standard_alpha else ip(p, r)) / pq
        state.p = p
        if not fletcher_reeves:
            state.r_prev = tuple(t.clone() for t in r)
        x = tscale(p, alpha) if x is None else tadd(x, p, alpha)
        if it < num_iter - 1:
            r = tadd(r, q, -alpha)
    if x is None:
        x = tuple(torch.zeros_like(t) for t in b)
    return x


def autograd_normal_equations(
    residual_fn: Callable[[Vars], Tensor], x: Vars
) -> tuple[Vars, Operator]:
    """Linearise ``residual_fn`` at ``x``: return ``b = -J^T r(x)`` and the operator ``v -> J^T J v``.

    Both come from autograd on one graph: ``J^T g`` is built with ``create_graph`` for a dummy
    ``g = r(x)`` (so it is also ``-b``), ``J v = d<J^T g, v>/dg`` and ``J^T (J v)`` is one more
    backward pass. The graph is kept alive by the returned operator.
    """
    with torch.enable_grad():
        xs = tuple(t.detach().requires_grad_(True) for t in x)
        r = residual_fn(xs)
        g = r.detach().requires_grad_(True)
        jtg = torch.autograd.grad(r, xs, g, create_graph=True)
    b = tuple(-t.detach() for t in jtg)

    def apply(v: Vars) -> Vars:
        with torch.enable_grad():
            jv = torch.autograd.grad(jtg, g, v, retain_graph=True)[0]
            out = torch.autograd.grad(r, xs, jv, retain_graph=True)
        return tuple(t.detach() for t in out)

    return b, apply


def gauss_newton_cg(
    residual_fn: Callable[[Vars], Tensor],
    x: Vars,
    num_cg_iter: int,
    num_gn_iter: int,
    *,
    precondition: Optional[Operator] = None,
    ip: Callable[[Vars, Vars], Tensor] = tdot,
    fletcher_reeves: bool = True,
    standard_alpha: bool = True,
) -> Vars:
    """``num_gn_iter`` Gauss-Newton steps, each solved by ``num_cg_iter`` CG iterations from 0.

    The CG direction is reset at every step (ATOM's ``GaussNewtonCG`` with no forgetting).
    Returns the new variables (detached).
    """
    x = tuple(t.detach() for t in x)
    for _ in range(num_gn_iter):
        b, A = autograd_normal_equations(residual_fn, x)
        dx = conjugate_gradient(
            A, b, num_cg_iter, precondition=precondition, ip=ip,
            fletcher_reeves=fletcher_reeves, standard_alpha=standard_alpha,
        )
        x = tuple((t + d).detach() for t, d in zip(x, dx))
    return x

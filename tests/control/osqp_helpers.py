"""One tight OSQP solve shared by the pusher-slider QP and MIQP tests."""

from __future__ import annotations

import osqp


def solve_accurately(qp, eps: float = 1e-10):
    """OSQP's result for ``qp`` (P, q, A, l, u) at tolerance ``eps``, polished."""
    s = osqp.OSQP()
    s.setup(
        qp.P,
        qp.q,
        qp.A,
        qp.l,
        qp.u,
        verbose=False,
        eps_abs=eps,
        eps_rel=eps,
        max_iter=200000,
        polishing=True,
    )
    return s.solve(raise_error=False)

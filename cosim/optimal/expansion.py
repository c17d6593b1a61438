"""The running cost's second-order expansion, one home for the averaged and cycle cases."""

from __future__ import annotations

from typing import Any

import sympy as sp

__all__ = ["cost_expansion", "lambdify"]


def lambdify(args: list, expr) -> Any:
    """``expr`` as a NumPy function of ``args`` (common subexpressions shared)."""
    return sp.lambdify(args, expr, modules="numpy", cse=True)


def cost_expansion(density: sp.Expr, x_syms, v_syms) -> list:
    """``[l, l_x, l_v, l_xx, l_vv, l_vx]`` of the cost density ``l`` [1/s]: what iLQR's
    backward pass reads (row vectors for the gradients)."""
    lx = sp.Matrix([density]).jacobian(x_syms)
    lv = sp.Matrix([density]).jacobian(v_syms)
    return [
        sp.Matrix([density]),
        lx,
        lv,
        sp.hessian(density, x_syms),
        sp.hessian(density, v_syms),
        lv.T.jacobian(x_syms),
    ]

"""Autograd around the C++ kernels: first order (table and positions) and the second order that a loss on the
density gradient (the normals) needs."""

from __future__ import annotations

import contextlib
import threading

import torch
from jaxtyping import Float
from torch import Tensor

_scope = threading.local()


@contextlib.contextmanager
def positions_gradient_only():
    """Inside, a backward pass through the hash grids skips the table's gradient: for `torch.autograd.grad` of the
    density with respect to the positions (the normals), which asks for nothing else. (The CPU autograd engine runs a
    backward on the thread that calls it, so the flag is per thread.)"""
    previous = getattr(_scope, "positions_only", False)
    _scope.positions_only = True
    try:
        yield
    finally:
        _scope.positions_only = previous


class HashGridFunction(torch.autograd.Function):
    """out [N, L*F] = encode(x [N, 3], table [L*T, F]) at level scales [L]."""

    @staticmethod
    def forward(ctx, module, x: Float[Tensor, "N 3"], table: Float[Tensor, "LT F"], scales: Float[Tensor, "L"], T: int):
        ctx.module, ctx.T = module, T
        ctx.save_for_backward(x, table, scales)
        return module.forward(x, table, scales, T)

    @staticmethod
    def backward(ctx, grad_out):
        x, table, scales = ctx.saved_tensors
        need_x = ctx.needs_input_grad[1]
        need_table = ctx.needs_input_grad[2] and not getattr(_scope, "positions_only", False)
        grad_x, grad_table = HashGridBackward.apply(
            ctx.module, grad_out.contiguous(), x, table, scales, ctx.T, need_x, need_table
        )
        return None, grad_x if need_x else None, grad_table if need_table else None, None, None


class HashGridBackward(torch.autograd.Function):
    """(grad_x, grad_table) from grad_out, itself differentiable in grad_out, x and table (second order through the
    position gradient; the table gradient's own second order is linear in grad_out only)."""

    @staticmethod
    def forward(ctx, module, grad_out, x, table, scales, T: int, need_x: bool, need_table: bool):
        ctx.module, ctx.T = module, T
        ctx.save_for_backward(grad_out, x, table, scales)
        grad_x = module.backward_x(grad_out, x, table, scales, T) if need_x else x.new_zeros(x.shape)
        if need_table:
            grad_table = module.backward_table(grad_out, x, table, scales, T)
        else:
            grad_table = table.new_zeros(0)
        return grad_x, grad_table

    @staticmethod
    def backward(ctx, gg_x, gg_table):
        grad_out, x, table, scales = ctx.saved_tensors
        module, T = ctx.module, ctx.T
        d_grad_out = d_x = d_table = None
        if gg_x is not None and torch.any(gg_x != 0):
            d_grad_out, d_x, d_table = module.backward_x_backward(
                gg_x.contiguous(), grad_out, x, table, scales, T, bool(ctx.needs_input_grad[3])
            )
            if not ctx.needs_input_grad[3]:
                d_table = None
            if not ctx.needs_input_grad[2]:
                d_x = None
        if gg_table is not None and gg_table.numel() == table.numel():
            # grad_table is linear in grad_out with the forward's weights: its adjoint is the forward itself.
            from_table = module.forward(x, gg_table.contiguous(), scales, T)
            d_grad_out = from_table if d_grad_out is None else d_grad_out + from_table
        return None, d_grad_out, d_x, d_table, None, None, None, None

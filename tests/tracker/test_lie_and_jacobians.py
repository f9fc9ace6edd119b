from __future__ import annotations

import torch

from tracker.lie import adjoint, inverse, se3_exp, se3_log
from tracker.projective import transfer, transfer_jacobians

D = torch.float64


def _random_poses(n, scale=0.3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return se3_exp(torch.randn(n, 6, generator=g, dtype=D) * scale)


def test_exp_log_round_trip_and_inverse():
    xi = torch.randn(200, 6, dtype=D, generator=torch.Generator().manual_seed(0)) * 1.2
    T = se3_exp(xi)
    # log inverts exp for rotation angles below pi; beyond, it returns the same motion with the angle 2 pi - theta
    principal = xi[:, 3:].norm(dim=1) < torch.pi - 1e-3
    assert principal.sum() > 150 and (~principal).sum() > 0
    assert torch.allclose(se3_log(T[principal]), xi[principal], atol=1e-9)
    assert torch.allclose(se3_exp(se3_log(T)), T, atol=1e-9)
    assert torch.all(se3_log(T)[:, 3:].norm(dim=1) <= torch.pi + 1e-9)
    xi, T = xi[:50], T[:50]
    assert torch.allclose(T @ inverse(T), torch.eye(4, dtype=D).expand(50, 4, 4), atol=1e-12)
    R = T[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=D).expand(50, 3, 3), atol=1e-12)
    assert torch.allclose(se3_log(se3_exp(torch.full((1, 6), 1e-9, dtype=D))), torch.full((1, 6), 1e-9, dtype=D), atol=1e-15)


def test_adjoint_property():
    T = _random_poses(5, 0.7)
    xi = torch.randn(5, 6, dtype=D) * 0.1
    assert torch.allclose(T @ se3_exp(xi) @ inverse(T), se3_exp((adjoint(T) @ xi[..., None])[..., 0]), atol=1e-10)


def test_transfer_jacobians_match_autograd():
    E = 7
    Ti, Tj = _random_poses(E, 0.2, 1), _random_poses(E, 0.2, 2)
    uv = torch.rand(E, 2, dtype=D) * torch.tensor([320.0, 240.0], dtype=D)
    d = torch.rand(E, dtype=D) * 0.5 + 0.3
    K = torch.tensor([250.0, 260.0, 160.0, 120.0], dtype=D)
    _, point_j, j_from_i = transfer(Ti, Tj, uv, d, K)
    Ji, Jj, Jd = transfer_jacobians(point_j, j_from_i, K)

    def f(xi_i, xi_j, dd):
        out, _, _ = transfer(se3_exp(xi_i) @ Ti, se3_exp(xi_j) @ Tj, uv, d + dd, K)
        return out

    zeros6, zeros1 = torch.zeros(E, 6, dtype=D), torch.zeros(E, dtype=D)
    for e in range(E):
        jac = torch.autograd.functional.jacobian(lambda a, b, c: f(a, b, c)[e], (zeros6, zeros6, zeros1))
        assert torch.allclose(jac[0][:, e], Ji[e], atol=1e-6, rtol=1e-6)
        assert torch.allclose(jac[1][:, e], Jj[e], atol=1e-6, rtol=1e-6)
        assert torch.allclose(jac[2][:, e], Jd[e], atol=1e-6, rtol=1e-6)


def test_the_numpy_code_equals_the_torch_reference():
    """CPU tensors without gradients go through numpy; it gives torch's values (small and large angles, a batch
    and a single transform), and a tensor that needs gradients still gets torch's differentiable code."""
    from tracker.lie import adjoint_torch, inverse_torch, se3_exp_torch, se3_log_torch

    g = torch.Generator().manual_seed(3)
    for scale in (1e-7, 1e-3, 0.3, 2.0):
        xi = torch.randn(40, 6, generator=g, dtype=D) * scale
        T = se3_exp_torch(xi)
        assert torch.allclose(se3_exp(xi), T, atol=1e-14, rtol=0)
        assert torch.allclose(se3_log(T), se3_log_torch(T), atol=1e-12, rtol=0)
        assert torch.equal(inverse(T), inverse_torch(T))
        assert torch.allclose(adjoint(T), adjoint_torch(T), atol=1e-14, rtol=0)
    single = se3_exp_torch(torch.tensor([[0.1, -0.2, 0.3, 0.02, 0.01, -0.03]], dtype=D))[0]
    assert se3_exp(torch.tensor([0.1, -0.2, 0.3, 0.02, 0.01, -0.03], dtype=D)).shape == (4, 4)
    assert torch.allclose(inverse(single), inverse_torch(single), atol=1e-15)
    xi = torch.full((2, 6), 0.1, dtype=D, requires_grad=True)
    out = se3_exp(xi)
    assert out.requires_grad and torch.allclose(out.detach(), se3_exp_torch(xi.detach()))


def test_pairwise_reprojection_in_numpy_equals_reproject():
    import numpy as np

    from tracker.projective import reproject, reproject_pairs

    g = torch.Generator().manual_seed(4)
    P, M = 3, 20
    j_from_i = _random_poses(P, 0.2, 5)
    uv = torch.rand(P, M, 2, generator=g, dtype=D) * 300
    d = torch.rand(P, M, generator=g, dtype=D) + 0.1
    K = torch.tensor([250.0, 260.0, 160.0, 120.0], dtype=D)
    expected, _ = reproject(j_from_i.repeat_interleave(M, 0), uv.reshape(-1, 2), d.reshape(-1), K)
    got = reproject_pairs(j_from_i.numpy(), uv.numpy(), d.numpy(), K.numpy())
    assert np.allclose(got.reshape(-1, 2), expected.numpy(), atol=1e-9, rtol=0)

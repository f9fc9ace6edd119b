"""SE(3) on batched torch tensors: 4x4 matrices, twists xi = (v, w) in R^6, left perturbations.

Functional core; every function takes and returns tensors with the shapes in its docstring. `se3_exp`, `se3_log`,
`inverse` and `adjoint` compute in numpy where their input is a CPU tensor that needs no gradient (the tracker's
windows: a few 4x4 matrices, where each of torch's small operations costs more than numpy's; `se3_exp` of one twist
0.33 ms in torch against tens of microseconds); elsewhere in torch (`*_torch`, the reference the numpy code is tested
against, and what autograd differentiates).
"""

from __future__ import annotations

import numpy as np
import torch


def _in_numpy(*tensors: torch.Tensor) -> bool:
    """Whether the numpy code may stand in: CPU floating tensors without autograd."""
    return all(t.device.type == "cpu" and not t.requires_grad and t.dtype in (torch.float64, torch.float32)
               for t in tensors)


def _hat_np(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3), as `hat`."""
    K = np.zeros(w.shape[:-1] + (3, 3), w.dtype)
    K[..., 0, 1], K[..., 0, 2] = -w[..., 2], w[..., 1]
    K[..., 1, 0], K[..., 1, 2] = w[..., 2], -w[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -w[..., 1], w[..., 0]
    return K


def _se3_exp_np(xi: np.ndarray) -> np.ndarray:
    v, w = xi[..., :3], xi[..., 3:]
    theta2 = (w * w).sum(-1)[..., None, None]
    theta = np.sqrt(np.maximum(theta2, 1e-24))
    small = theta2 < 1e-10
    K = _hat_np(w)
    KK = K @ K
    sin, cos = np.sin(theta), np.cos(theta)
    a = np.where(small, 1 - theta2 / 6, sin / theta)
    b = np.where(small, 0.5 - theta2 / 24, (1 - cos) / np.maximum(theta2, 1e-24))
    c = np.where(small, 1.0 / 6 - theta2 / 120, (theta - sin) / np.maximum(theta2 * theta, 1e-30))
    eye = np.eye(3, dtype=xi.dtype)
    out = np.zeros(xi.shape[:-1] + (4, 4), xi.dtype)
    out[..., :3, :3] = eye + a * K + b * KK
    out[..., :3, 3] = ((eye + b * K + c * KK) @ v[..., None])[..., 0]
    out[..., 3, 3] = 1
    return out


def _so3_log_np(R: np.ndarray) -> np.ndarray:
    cos = np.clip((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2, -1 + 1e-7, 1 - 1e-7)
    theta = np.arccos(cos)
    vee = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    scale = np.where(theta < 1e-5, 0.5 + theta**2 / 12, theta / (2 * np.sin(theta)))
    return vee * scale[..., None]


def _se3_log_np(T: np.ndarray) -> np.ndarray:
    w = _so3_log_np(T[..., :3, :3])
    theta2 = (w * w).sum(-1)[..., None, None]
    theta = np.sqrt(np.maximum(theta2, 1e-24))
    K = _hat_np(w)
    small = theta2 < 1e-10
    with np.errstate(invalid="ignore", divide="ignore"):
        coef = np.where(small, 1.0 / 12 + theta2 / 720,
                        (1 - theta * np.sin(theta) / (2 * (1 - np.cos(theta)))) / np.maximum(theta2, 1e-24))
    V_inv = np.eye(3, dtype=T.dtype) - 0.5 * K + coef * (K @ K)
    return np.concatenate([(V_inv @ T[..., :3, 3:4])[..., 0], w], -1)


def _inverse_np(T: np.ndarray) -> np.ndarray:
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3:4] = -Rt @ T[..., :3, 3:4]
    out[..., 3, 3] = 1
    return out


def _adjoint_np(T: np.ndarray) -> np.ndarray:
    R = T[..., :3, :3]
    out = np.zeros(T.shape[:-2] + (6, 6), T.dtype)
    out[..., :3, :3] = R
    out[..., :3, 3:] = _hat_np(T[..., :3, 3]) @ R
    out[..., 3:, 3:] = R
    return out


def hat(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) skew-symmetric matrix [w]x."""
    zero = torch.zeros_like(w[..., 0])
    return torch.stack(
        [
            torch.stack([zero, -w[..., 2], w[..., 1]], -1),
            torch.stack([w[..., 2], zero, -w[..., 0]], -1),
            torch.stack([-w[..., 1], w[..., 0], zero], -1),
        ],
        -2,
    )


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector -> (..., 3, 3) rotation (Rodrigues, Taylor-safe near zero)."""
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-10
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    K = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """(..., 6) twist (v, w) -> (..., 4, 4) rigid transform."""
    return torch.from_numpy(_se3_exp_np(xi.numpy())) if _in_numpy(xi) else se3_exp_torch(xi)


def se3_exp_torch(xi: torch.Tensor) -> torch.Tensor:
    """`se3_exp` in torch. The rotation is `so3_exp(w)`, computed here from the same terms (the same values, half
    the small tensor operations)."""
    v, w = xi[..., :3], xi[..., 3:]
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-10
    K = hat(w)
    KK = K @ K
    sin, cos = torch.sin(theta), torch.cos(theta)
    a = torch.where(small, 1 - theta2 / 6, sin / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - cos) / theta2.clamp_min(1e-24))
    c = torch.where(small, 1.0 / 6 - theta2 / 120, (theta - sin) / (theta2 * theta).clamp_min(1e-30))
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(K.shape)
    V = eye + b * K + c * KK
    out = torch.zeros(xi.shape[:-1] + (4, 4), dtype=xi.dtype, device=xi.device)
    out[..., :3, :3] = eye + a * K + b * KK
    out[..., :3, 3] = (V @ v[..., None])[..., 0]
    out[..., 3, 3] = 1
    return out


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3) rotation vector (angles below pi)."""
    cos = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2).clamp(-1 + 1e-7, 1 - 1e-7)
    theta = torch.acos(cos)
    vee = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    scale = torch.where(theta < 1e-5, 0.5 + theta**2 / 12, theta / (2 * torch.sin(theta)))
    return vee * scale[..., None]


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) -> (..., 6) twist (v, w) with se3_exp(se3_log(T)) = T."""
    return torch.from_numpy(_se3_log_np(T.numpy())) if _in_numpy(T) else se3_log_torch(T)


def se3_log_torch(T: torch.Tensor) -> torch.Tensor:
    """`se3_log` in torch."""
    w = so3_log(T[..., :3, :3])
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    K = hat(w)
    small = theta2 < 1e-10
    coef = torch.where(
        small, 1.0 / 12 + theta2 / 720, (1 - theta * torch.sin(theta) / (2 * (1 - torch.cos(theta)))) / theta2.clamp_min(1e-24)
    )
    eye = torch.eye(3, dtype=T.dtype, device=T.device).expand(K.shape)
    V_inv = eye - 0.5 * K + coef * (K @ K)
    v = (V_inv @ T[..., :3, 3:4])[..., 0]
    return torch.cat([v, w], -1)


def inverse(T: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) rigid -> its inverse."""
    return torch.from_numpy(_inverse_np(T.numpy())) if _in_numpy(T) else inverse_torch(T)


def inverse_torch(T: torch.Tensor) -> torch.Tensor:
    """`inverse` in torch."""
    R, t = T[..., :3, :3], T[..., :3, 3:4]
    out = torch.zeros_like(T)
    out[..., :3, :3] = R.transpose(-1, -2)
    out[..., :3, 3:4] = -R.transpose(-1, -2) @ t
    out[..., 3, 3] = 1
    return out


def adjoint(T: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) -> (..., 6, 6) with T Exp(xi) T^-1 = Exp(Ad(T) xi), for xi = (v, w)."""
    return torch.from_numpy(_adjoint_np(T.numpy())) if _in_numpy(T) else adjoint_torch(T)


def adjoint_torch(T: torch.Tensor) -> torch.Tensor:
    """`adjoint` in torch."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = torch.zeros(T.shape[:-2] + (6, 6), dtype=T.dtype, device=T.device)
    out[..., :3, :3] = R
    out[..., :3, 3:] = hat(t) @ R
    out[..., 3:, 3:] = R
    return out

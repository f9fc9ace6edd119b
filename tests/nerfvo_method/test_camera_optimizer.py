"""The relative pull of the keyframe pose corrections."""

from __future__ import annotations

import torch
from nerfstudio.cameras.lie_groups import exp_map_SE3

from nerfvo_method.camera_optimizer import NerfVOCameraOptimizerConfig, relative_pose_errors


def _cameras(count: int, generator: torch.Generator) -> torch.Tensor:
    rotation = torch.linalg.qr(torch.randn(count, 3, 3, generator=generator))[0]
    rotation = rotation * torch.det(rotation)[:, None, None]  # proper rotations
    return torch.cat([rotation, torch.randn(count, 3, 1, generator=generator)], dim=-1)  # (K, 3, 4)


def _rigid_correction(camera_to_world: torch.Tensor, tangent: torch.Tensor) -> torch.Tensor:
    """The per-camera corrections (nerfstudio's: rotation about the centre, then a shift) that move every camera by
    one world transform G: R_c = R_G, t_c = R_G p + t_G - p."""
    move = exp_map_SE3(tangent[None])[0]
    centres = camera_to_world[:, :, 3]
    shift = centres @ move[:, :3].T + move[:, 3] - centres
    return torch.cat([move[:, :3].expand(len(centres), 3, 3), shift[..., None]], dim=-1)


def test_a_rigid_move_of_every_keyframe_has_no_relative_error():
    generator = torch.Generator().manual_seed(0)
    cameras = _cameras(7, generator)
    correction = _rigid_correction(cameras, torch.tensor([0.1, -0.2, 0.05, 0.02, 0.03, -0.04]))
    trans, rot = relative_pose_errors(correction, cameras)
    assert trans.abs().max() < 1e-5 and rot.abs().max() < 1e-6


def test_a_shift_of_one_keyframe_is_the_error_of_its_two_pairs_only():
    generator = torch.Generator().manual_seed(1)
    cameras = _cameras(6, generator)
    correction = torch.cat([torch.eye(3).expand(6, 3, 3), torch.zeros(6, 3, 1)], dim=-1).clone()
    correction[3, :, 3] = torch.tensor([0.0, 0.02, 0.0])
    trans, rot = relative_pose_errors(correction, cameras)
    assert torch.allclose(trans.norm(dim=-1), torch.tensor([0.0, 0.0, 0.02, 0.02, 0.0]), atol=1e-6)
    assert rot.abs().max() == 0
    # a rotation of keyframe 2 about its centre: the rotation error of its two pairs, (1, 2) and (2, 3), is the angle
    correction = torch.cat([torch.eye(3).expand(6, 3, 3), torch.zeros(6, 3, 1)], dim=-1).clone()
    correction[2, :, :3] = exp_map_SE3(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.03]]))[0, :, :3]
    _, rot = relative_pose_errors(correction, cameras)
    assert torch.allclose(rot.norm(dim=-1), torch.tensor([0.0, 0.03, 0.03, 0.0, 0.0]), atol=1e-4)


def test_the_optimizer_adds_the_relative_pull_and_its_gradient_undoes_a_local_change():
    generator = torch.Generator().manual_seed(2)
    cameras = _cameras(5, generator)
    config = NerfVOCameraOptimizerConfig(mode="SE3", trans_l2_penalty=0.0, rot_l2_penalty=0.0,
                                         relative_trans_penalty=1.0, relative_rot_penalty=1.0)
    optimizer = config.setup(num_cameras=8, device="cpu")
    losses: dict = {}
    optimizer.get_loss_dict(losses)
    assert "camera_opt_relative" not in losses  # no keyframe poses given yet
    optimizer.set_keyframe_poses(cameras)
    with torch.no_grad():
        optimizer.pose_adjustment[2, 1] = 0.05  # keyframe 2 moved along y alone
    optimizer.get_loss_dict(losses)
    loss = losses["camera_opt_relative"]
    assert loss > 0
    loss.backward()
    grad = optimizer.pose_adjustment.grad
    assert grad[2, 1] > 0  # descending moves keyframe 2 back
    assert grad[5:].abs().max() == 0  # slots past the keyframes given are not touched
    # off by default: nerfstudio's absolute pull only
    default = NerfVOCameraOptimizerConfig(mode="SE3").setup(num_cameras=8, device="cpu")
    default.set_keyframe_poses(cameras)
    losses = {}
    default.get_loss_dict(losses)
    assert set(losses) == {"camera_opt_regularizer"}


def _compose_rigid_moves(increments: torch.Tensor, centres: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Slow reference for the chained corrections: keyframe k's rotation and centre after the world moves of slots
    0..k applied one after the other, slot j's a rotation by its angles about centre j, then its shift."""
    rotations, moved = [], []
    for k in range(len(centres)):
        rotation, centre = torch.eye(3), centres[k].clone()
        for j in range(k + 1):
            turn = exp_map_SE3(torch.cat([torch.zeros(3), increments[j, 3:]])[None])[0, :, :3]
            rotation, centre = turn @ rotation, turn @ (centre - centres[j]) + centres[j] + increments[j, :3]
        rotations.append(rotation)
        moved.append(centre)
    return torch.stack(rotations), torch.stack(moved)


def test_chained_corrections_compose_the_rigid_moves_along_the_keyframes():
    generator = torch.Generator().manual_seed(3)
    cameras = _cameras(6, generator)
    config = NerfVOCameraOptimizerConfig(mode="SE3", chained=True)
    optimizer = config.setup(num_cameras=8, device="cpu")
    optimizer.set_keyframe_poses(cameras)
    increments = torch.randn(8, 6, generator=generator) * 1e-3
    increments[0] = 0.0  # the gauge's increment stays zero (the model freezes it)
    with torch.no_grad():
        optimizer.pose_adjustment.copy_(increments)
    correction = optimizer(torch.arange(6))
    rotations, centres = _compose_rigid_moves(increments[:6], cameras[:, :, 3])
    assert torch.allclose(correction[:, :, :3], rotations, atol=1e-5)  # second order in the 1e-3 angles
    assert torch.allclose(cameras[:, :, 3] + correction[:, :, 3], centres, atol=1e-4)
    assert correction[0].sub(torch.eye(3, 4)).abs().max() == 0  # the gauge is not moved
    # one increment moves its keyframe and every later one rigidly: their relative poses do not change
    single = torch.zeros(8, 6)
    single[3] = torch.tensor([0.01, -0.02, 0.005, 0.002, -0.001, 0.003])
    with torch.no_grad():
        optimizer.pose_adjustment.copy_(single)
    trans, rot = relative_pose_errors(optimizer(torch.arange(6)), cameras)
    assert trans[[0, 1, 3, 4]].abs().max() < 1e-5 and rot[[0, 1, 3, 4]].abs().max() < 1e-5
    assert trans[2].norm() > 1e-3  # the pair (2, 3) carries the whole move
    # nerfstudio's pull acts on each keyframe's correction, so it grows with the keyframes the increment moves
    losses: dict = {}
    optimizer.get_loss_dict(losses)
    tangent_norms = optimizer.tangents()[:, :3].norm(dim=-1)
    assert tangent_norms[3:].min() > 0 and tangent_norms[:3].max() == 0
    expected = tangent_norms.mean() * config.trans_l2_penalty + optimizer.tangents()[:, 3:].norm(dim=-1).mean() * (
        config.rot_l2_penalty)
    assert torch.allclose(losses["camera_opt_regularizer"], expected)
    # a checkpoint carries the centres: a fresh optimizer loaded from it gives the same corrections at once
    loaded = config.setup(num_cameras=8, device="cpu")
    loaded.load_state_dict(optimizer.state_dict())
    assert torch.equal(loaded(torch.arange(6)), optimizer(torch.arange(6)))

"""The model's extra losses on a real pipeline built from a tiny sequence."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
import torch
from nerfstudio.field_components.field_heads import FieldHeadNames


def _pipeline(data, run_dir, model=None, dense_prior=None, **parser):
    from nerfvo_method.method import build_method
    from nerfvo_method.profiles import apply_cpu_profile

    config = build_method().config
    apply_cpu_profile(config)
    for key, value in (model or {}).items():
        setattr(config.pipeline.model, key, value)
    for key, value in parser.items():
        assert hasattr(config.pipeline.datamanager.dataparser, key), key
        setattr(config.pipeline.datamanager.dataparser, key, value)
    if dense_prior is not None:
        config.pipeline.datamanager.dense.backend = dense_prior
    config.pipeline.datamanager.dataparser.data = data
    config.pipeline.datamanager.dataparser.run_dir = run_dir
    config.pipeline.datamanager.train_num_rays_per_batch = 256
    return config.pipeline.setup(device="cpu", test_mode="val")


@pytest.mark.parametrize("prior", ["ground-truth", "mvs"])
def test_depth_and_normal_losses_are_computed_from_the_priors(tiny_sequence, tmp_path, prior):
    pose_source = "ground-truth" if prior == "ground-truth" else "tracker"
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source=pose_source, dense_prior=prior)
    pipeline.train()
    ray_bundle, batch = pipeline.datamanager.next_train(0)
    assert {"prior_depth", "prior_depth_mask", "prior_normal", "prior_normal_mask"} <= set(batch)
    assert batch["prior_depth_mask"].any()
    outputs = pipeline.model(ray_bundle)
    normals = outputs["normals_world"]
    assert normals.min() < 0 and torch.allclose(normals.norm(dim=-1), torch.ones(len(normals)), atol=1e-3)
    metrics = pipeline.model.get_metrics_dict(outputs, batch)
    losses = pipeline.model.get_loss_dict(outputs, batch, metrics)
    assert torch.isfinite(losses["depth_loss"]) and losses["depth_loss"] > 0
    if batch["prior_normal_mask"].any():
        assert torch.isfinite(losses["normal_loss"]) and losses["normal_loss"] > 0
    sum(losses.values()).backward()
    if prior == "mvs":
        assert list((tmp_path / "keyframes").glob("*.npz"))


def test_ground_truth_prior_depth_is_the_scaled_dataset_depth(tiny_sequence, tmp_path):
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="ground-truth")
    datamanager = pipeline.datamanager
    outputs = datamanager.train_dataparser_outputs
    stream = outputs.metadata["frame_stream"]
    store = datamanager.store
    assert store.count == len(stream)
    slot = store.slot_of(3)
    gt = torch.from_numpy(stream.gt_depth(3))
    assert torch.allclose(store.depth[slot], gt, atol=1e-5)  # metric poses: the metric depth, unaligned
    # the rays carry it in NeRF units
    _, batch = datamanager.next_train(0)
    slots, y, x = batch["indices"].T
    expected = store.depth[slots, y, x] * outputs.dataparser_scale
    assert torch.allclose(batch["prior_depth"][:, 0], expected, atol=1e-6)


def test_first_keyframe_is_the_gauge_of_the_pose_correction(tiny_sequence, tmp_path):
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="none")
    optimizer = pipeline.model.camera_optimizer
    # a gradient step reaches every keyframe's correction but the first one's
    (optimizer(torch.tensor([2, 0, 1, 3])) * torch.randn(4, 3, 4)).sum().backward()
    grad = optimizer.pose_adjustment.grad
    assert torch.all(grad[0] == 0) and grad[1:4].abs().sum() > 0
    with torch.no_grad():
        optimizer.pose_adjustment[1:].normal_(0, 0.1)
    # the first keyframe stays at identity wherever it stands in a batch; the others are corrected, also when
    # asked for alone or first (nerfstudio's non_trainable_camera_indices would give the first entry identity)
    corrections = optimizer(torch.tensor([2, 0, 1]))
    assert torch.allclose(corrections[1], torch.eye(4)[:3, :4])
    assert not torch.allclose(corrections[0], torch.eye(4)[:3, :4])
    assert not torch.allclose(optimizer(torch.tensor([2]))[0], torch.eye(4)[:3, :4])
    refined = pipeline.refined_world_from_cam()
    cameras = pipeline.datamanager.train_dataparser_outputs.metadata["world_from_cam"]
    keyframes = pipeline.datamanager.keyframe_positions()
    assert np.allclose(refined[0], cameras[keyframes[0]], atol=1e-5)  # the gauge keeps its tracker pose
    assert not np.allclose(refined[2], cameras[keyframes[2]], atol=1e-3)  # the others carry their corrections


def test_the_pose_corrections_are_pulled_towards_the_tracker_pose(tiny_sequence, tmp_path):
    """The training loss carries nerfstudio's pull of each correction towards zero (the tracker's pose); its gradient
    shrinks every trainable correction and reaches neither the gauge nor a keyframe still in the tracker's window."""
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="none")
    pipeline.train()
    optimizer = pipeline.model.camera_optimizer
    with torch.no_grad():
        optimizer.pose_adjustment[1:].normal_(0, 0.1)
    _, loss_dict, _ = pipeline.get_train_loss_dict(0)
    trainable = torch.ones(len(optimizer.pose_adjustment), dtype=torch.bool)
    trainable[2] = False  # as if keyframe 2 were still in the tracker's window
    pipeline.model.set_trainable_cameras(trainable)
    optimizer.pose_adjustment.grad = None
    loss_dict["camera_opt_regularizer"].backward()
    grad, correction = optimizer.pose_adjustment.grad, optimizer.pose_adjustment.detach()
    assert torch.all(grad[0] == 0) and torch.all(grad[2] == 0)
    moved = trainable.clone()
    moved[0] = False  # the gauge
    # a gradient step shortens the translation and the rotation part of every other correction
    assert torch.all((grad[moved, :3] * correction[moved, :3]).sum(-1) > 0)
    assert torch.all((grad[moved, 3:] * correction[moved, 3:]).sum(-1) > 0)


def test_normal_loss_trains_the_density_through_its_gradient(tiny_sequence, tmp_path):
    """nerfstudio's normals carry no graph; ours do in training, so the normal loss reaches the hash grid and the
    density MLP through the density gradient, not only through the rendering weights."""
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="ground-truth")
    pipeline.train()
    model = pipeline.model
    assert model.field.differentiable_normals
    ray_bundle, batch = pipeline.datamanager.next_train(0)
    grads = {}
    for differentiable in (True, False):
        model.field.differentiable_normals = differentiable
        model.zero_grad()
        torch.manual_seed(0)
        outputs = model(ray_bundle)
        losses = model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))
        losses["normal_loss"].backward(retain_graph=True)  # the ray bundle (camera optimizer) is shared
        table = model.field.mlp_base.model[0].hash_table  # MLPWithHashEncoding's torch path: (encoding, mlp)
        grads[differentiable] = table.grad.clone()
    assert torch.isfinite(grads[True]).all() and grads[True].abs().sum() > 0
    assert (grads[True] - grads[False]).abs().sum() > 0.1 * grads[True].abs().sum()


def test_poses_from_a_trajectory_file_train_the_frames_it_has(tiny_sequence, tmp_path):
    """--pose-source file (another system's trajectory, at its own scale): the frames it has, at its poses."""
    from dataparsers.detect import open_stream
    from tracker.trajectory_io import write_tum

    stream = open_stream(tiny_sequence)
    gt = stream.gt_poses()
    keep = np.array([i for i in range(len(stream)) if i not in (3, 7)])
    poses = gt[keep].copy()
    poses[:, :3, 3] *= 3.0  # any scale
    write_tum(tmp_path / "colmap.txt", stream.timestamps[keep], poses)
    pipeline = _pipeline(tiny_sequence, tmp_path / "run", pose_source="file", poses_file=tmp_path / "colmap.txt",
                         dense_prior="none")
    datamanager = pipeline.datamanager
    assert datamanager.store.count == len(keep)
    assert np.array_equal(datamanager.keyframe_positions(), keep)
    _, tracked = datamanager.tracked_every_frame()
    assert np.isnan(tracked[[3, 7]]).all()
    assert np.allclose(tracked[keep], poses, atol=1e-6)
    ray_bundle, batch = datamanager.next_train(0)
    assert torch.isfinite(ray_bundle.origins).all()


@pytest.mark.parametrize("content, message", [
    (None, "no such trajectory file"),
    ("0.0 1 2 3\n", "expected 8 columns"),
    ("1000.0 0 0 0 0 0 0 1\n2000.0 0 0 0 0 0 0 1\n", "0 of its poses match"),
])
def test_a_bad_trajectory_file_is_a_clear_error(tiny_sequence, tmp_path, content, message):
    from dataparsers.stream import DataError

    path = tmp_path / "poses.txt"
    if content is not None:
        path.write_text(content)
    with pytest.raises(DataError, match=message) as caught:
        _pipeline(tiny_sequence, tmp_path / "run", pose_source="file", poses_file=path, dense_prior="none")
    assert str(path) in str(caught.value)


def test_normals_of_the_first_rays_only_give_the_same_losses_over_those_rays(tiny_sequence, tmp_path):
    """`normal_num_rays` (the CPU profile's): the density gradient of the first rays only, which the datamanager fills
    with the rays that have a prior normal; colours and depths stay those of the full computation and the normal
    losses become their means over the first rays."""
    from nerfvo_method.losses import normal_consistency_loss

    nerfacto_normal_losses = {"orientation_loss_mult": 1e-4, "pred_normal_loss_mult": 1e-3}  # nerfacto's; off in ours
    pipeline = _pipeline(tiny_sequence, tmp_path, nerfacto_normal_losses, pose_source="ground-truth",
                         dense_prior="ground-truth")
    pipeline.train()
    model, k = pipeline.model, 64
    ray_bundle, batch = pipeline.datamanager.next_train(0)
    mask = batch["prior_normal_mask"][:, 0]
    assert mask.any() and not mask.all()  # the tiny sequence's depth has holes at its far plane
    assert not (mask[1:] & ~mask[:-1]).any()  # rays with a prior normal first
    runs = {}
    for subset in (0, k):
        model.config.normal_num_rays = model.field.normal_num_rays = subset
        torch.manual_seed(0)  # the same stratified samples
        with torch.no_grad():
            outputs = model(ray_bundle)
        runs[subset] = outputs, model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))
    (full, full_losses), (part, part_losses) = runs[0], runs[k]
    assert torch.allclose(full["rgb"], part["rgb"], atol=1e-5)
    assert torch.allclose(full["depth"], part["depth"], atol=1e-5)
    assert torch.allclose(full["normals_world"][:k], part["normals_world"][:k], atol=1e-5)
    facing = -torch.nn.functional.normalize(ray_bundle.directions[k:], dim=-1)
    assert torch.allclose(part["normals_world"][k:], facing, atol=1e-4)
    config = model.config
    expected = {
        "orientation_loss": config.orientation_loss_mult * full["rendered_orientation_loss"][:k].mean(),
        "pred_normal_loss": config.pred_normal_loss_mult * full["rendered_pred_normal_loss"][:k].mean(),
        "normal_loss": config.normal_loss_mult
        * normal_consistency_loss(full["normals_world"][:k], batch["prior_normal"][:k], batch["prior_normal_mask"][:k]),
    }
    for name, value in expected.items():
        assert torch.isclose(part_losses[name], value, rtol=1e-4), name
    assert torch.isclose(part_losses["depth_loss"], full_losses["depth_loss"], rtol=1e-5)


def test_a_render_without_normals_skips_the_predicted_normal_mlp(tiny_sequence, tmp_path):
    """Evaluation renders with `predict_normals` off: the predicted-normal MLP, whose output nerfacto would not read,
    is not run, and the colours and depths are those of nerfacto's field with it."""
    from nerfstudio.fields.nerfacto_field import NerfactoField

    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="none")
    pipeline.eval()
    model = pipeline.model
    assert model.field.use_pred_normals
    ray_bundle, _ = pipeline.datamanager.next_train(0)
    ray_samples, _, _ = model.proposal_sampler(model.collider(ray_bundle), density_fns=model.density_fns)
    calls = []
    handle = model.field.mlp_pred_normals.register_forward_hook(lambda *args: calls.append(1))
    with torch.no_grad():
        ours = model.field(ray_samples, compute_normals=False)
        assert not calls
        nerfacto = NerfactoField.forward(model.field, ray_samples, compute_normals=False)
        assert calls  # the hook sees the MLP when nerfacto's own forward runs it
    handle.remove()
    assert model.field.use_pred_normals  # restored
    for name, value in ours.items():  # the colour to rounding: its head's first layer is computed by parts
        if name == FieldHeadNames.RGB:
            torch.testing.assert_close(value, nerfacto[name], rtol=0, atol=1e-6)
        else:
            assert torch.equal(value, nerfacto[name]), name


@pytest.mark.parametrize("average_appearance", [True, False])
def test_a_render_computes_the_colour_head_by_parts(tiny_sequence, tmp_path, average_appearance):
    """Renders compute the colour head's first layer per ray (direction), per render (appearance) and per sample
    (density embedding) instead of on nerfacto's concatenation per sample: the same colours to rounding, and
    nerfacto's own code wherever autograd is on."""
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="none")
    model = pipeline.model
    field = model.field
    field.use_average_appearance_embedding = average_appearance
    with torch.no_grad():  # an appearance embedding that is not all alike, and a colour head that is not about
        field.embedding_appearance.embedding.weight.normal_(0.0, 1.0)  # constant (at its start it is, to 1e-3,
        field.mlp_head.layers[0].weight.normal_(0.0, 0.5)  # which left the check below to chance), as after training
    pipeline.eval()
    ray_bundle, _ = pipeline.datamanager.next_train(0)
    with torch.no_grad():
        ray_samples, _, _ = model.proposal_sampler(model.collider(ray_bundle), density_fns=model.density_fns)
        _, embedding = field.get_density(ray_samples)
        with mock.patch.object(field, "use_pred_normals", False):  # as a render without normals runs it
            assert field._renders_rgb_by_parts(ray_samples)
            ours = field.get_outputs(ray_samples, embedding)[FieldHeadNames.RGB]
            reference = field._render_rgb_reference(ray_samples, embedding)
    assert ours.shape == reference.shape == (*ray_samples.shape, 3)
    torch.testing.assert_close(ours, reference, rtol=0, atol=1e-6)
    assert (reference.std(dim=0) > 1e-3).any()  # colours that differ between rays: the comparison means something
    with mock.patch.object(field, "use_pred_normals", False):
        assert not field._renders_rgb_by_parts(ray_samples)  # autograd on: nerfacto's code
        pipeline.train()
        with torch.no_grad():
            assert not field._renders_rgb_by_parts(ray_samples)  # training


@pytest.mark.parametrize("normal_loss_mult", [1e-5, 0.0])
def test_training_computes_only_the_normals_that_a_loss_reads(tiny_sequence, tmp_path, normal_loss_mult):
    """NeRF-VO's loss (rgb, depth, normal, proposal, distortion) has neither of nerfacto's normal losses: training
    never runs the predicted-normal MLP, and without the normal loss it computes no density gradient either."""
    from nerfvo_method.field import NerfVOField

    pipeline = _pipeline(tiny_sequence, tmp_path, {"normal_loss_mult": normal_loss_mult},
                         pose_source="ground-truth", dense_prior="ground-truth")
    pipeline.train()
    model = pipeline.model
    calls = {"mlp": 0, "gradient": 0}
    model.field.mlp_pred_normals.register_forward_hook(lambda *args: calls.__setitem__("mlp", calls["mlp"] + 1))
    get_normals = NerfVOField.get_normals

    def counted(field):
        calls["gradient"] += 1
        return get_normals(field)

    ray_bundle, batch = pipeline.datamanager.next_train(0)
    with mock.patch.object(NerfVOField, "get_normals", counted):
        outputs = model(ray_bundle)
        losses = model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))
    assert calls["mlp"] == 0
    assert "orientation_loss" not in losses and "pred_normal_loss" not in losses
    assert ("normal_loss" in losses) == (normal_loss_mult > 0)
    assert (calls["gradient"] > 0) == (normal_loss_mult > 0)
    sum(losses.values()).backward()  # trains without them
    if normal_loss_mult > 0:  # the predicted normals read by nerfacto are the density-gradient ones
        k = model.field.normal_num_rays
        assert torch.allclose(outputs["pred_normals"][:k], outputs["normals"][:k])


def test_a_render_averages_the_appearance_of_the_filled_slots_only(tiny_sequence, tmp_path):
    """The store has a slot for every frame and keyframes fill some of them: a render's appearance embedding (the
    average, nerfacto's default) is the mean of the filled slots' rows, not of every row (the unfilled keep their
    random start); each training step sets the count from the store, and a pipeline that loads the checkpoint
    renders with the same. (Here every frame is a keyframe; the streaming test checks the count with fewer.)"""
    pipeline = _pipeline(tiny_sequence, tmp_path / "run", pose_source="ground-truth", dense_prior="none")
    field = pipeline.model.field
    rows = field.embedding_appearance.embedding.weight
    with torch.no_grad():
        torch.testing.assert_close(field._appearance(), rows.mean(dim=0))  # before any step: nerfacto's mean
    pipeline.train()
    pipeline.get_train_loss_dict(0)
    assert int(field.embedding_appearance.filled) == pipeline.datamanager.store.count == len(rows)
    filled = len(rows) // 2
    pipeline.model.set_filled_slots(filled)
    pipeline.eval()
    with torch.no_grad():
        expected = rows[:filled].mean(dim=0)
        assert not torch.allclose(expected, rows.mean(dim=0), atol=1e-3)
        torch.testing.assert_close(field._appearance(), expected)
        torch.testing.assert_close(field.embedding_appearance.mean(dim=0), expected)  # nerfacto's own render path
    loaded = _pipeline(tiny_sequence, tmp_path / "loaded", pose_source="ground-truth", dense_prior="none")
    loaded.load_pipeline(pipeline.state_dict(), step=1)
    with torch.no_grad():
        torch.testing.assert_close(loaded.model.field._appearance(), expected)

"""Coarse-to-fine hash grid levels: BARF's window, its schedule, the hook on the encoding and the model's callback."""

from __future__ import annotations

import pytest
import torch
from nerfstudio.engine.callbacks import TrainingCallbackAttributes, TrainingCallbackLocation

from nerfvo_method.coarse_to_fine import LevelWeighting, alpha_at, field_hash_encoding, level_weights
from nerfvo_method.hashgrid.encoding import CPUHashEncoding
from test_model_losses import _pipeline


def test_level_weights_follow_barfs_window():
    assert torch.equal(level_weights(0.0, 4), torch.zeros(4))
    w = level_weights(2.5, 4)
    assert torch.allclose(w, torch.tensor([1.0, 1.0, 0.5, 0.0]), atol=1e-6)
    assert torch.equal(level_weights(4.0, 4), torch.ones(4))
    assert torch.equal(level_weights(9.0, 4), torch.ones(4))
    # monotone in alpha, level by level
    assert bool((level_weights(1.3, 4) <= level_weights(1.7, 4)).all())


def test_alpha_ramps_over_the_span():
    assert alpha_at(0, (100, 300), 8, 2.0) == 2.0
    assert alpha_at(100, (100, 300), 8, 2.0) == 2.0
    assert alpha_at(200, (100, 300), 8, 2.0) == pytest.approx(5.0)
    assert alpha_at(300, (100, 300), 8, 2.0) == 8.0
    assert alpha_at(10_000, (100, 300), 8, 2.0) == 8.0
    assert alpha_at(0, (0, 0), 8, 2.0) == 8.0  # off: every level on


@pytest.mark.parametrize("use_extension", [True, False])
def test_hook_masks_levels_and_their_gradients(use_extension):
    torch.manual_seed(0)
    encoding = CPUHashEncoding(num_levels=4, min_res=4, max_res=32, log2_hashmap_size=8, features_per_level=2,
                               implementation="torch")
    encoding.use_extension = use_extension
    x = torch.rand(64, 3)
    plain = encoding(x).detach()
    weighting = LevelWeighting(encoding)
    assert torch.equal(encoding(x), plain)  # no weights set: nerfacto's output
    weighting.set_alpha(1.5)
    out = encoding(x)
    expected = plain * torch.tensor([1.0, 1.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0])
    assert torch.allclose(out, expected, atol=1e-6)
    out.sum().backward()
    grad = encoding.hash_table.grad.reshape(4, -1, 2)  # (levels, table, features): level-major rows
    assert grad[0].abs().sum() > 0 and grad[1].abs().sum() > 0
    assert grad[2].abs().sum() == 0 and grad[3].abs().sum() == 0  # levels off get no gradient
    weighting.set_alpha(4.0)
    assert weighting.weights is None and torch.equal(encoding(x), plain)


def test_model_sets_the_levels_from_the_training_step(tiny_sequence, tmp_path):
    pipeline = _pipeline(tiny_sequence, tmp_path, model={"coarse_to_fine_iters": (10, 30),
                                                        "coarse_to_fine_start_levels": 2.0},
                         pose_source="ground-truth", dense_prior="ground-truth")
    model = pipeline.model
    encoding = field_hash_encoding(model.field)
    assert model.level_weighting is not None and model.level_weighting.num_levels == encoding.num_levels == 8
    callbacks = [c for c in model.get_training_callbacks(TrainingCallbackAttributes(None, None, pipeline, None))
                 if TrainingCallbackLocation.BEFORE_TRAIN_ITERATION in c.where_to_run]
    for step, on in ((0, 2), (20, 5), (30, 8)):
        for callback in callbacks:
            callback.run_callback_at_location(step, TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
        weights = model.level_weighting.weights
        levels_on = 8 if weights is None else int((weights.reshape(8, -1)[:, 0] == 1).sum())
        assert levels_on == on, step
    # a training step with the fine levels off trains only the coarse levels' table rows
    for callback in callbacks:
        callback.run_callback_at_location(0, TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
    pipeline.train()
    ray_bundle, batch = pipeline.datamanager.next_train(0)
    outputs = pipeline.model(ray_bundle)
    losses = model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))
    sum(losses.values()).backward()
    grad = encoding.hash_table.grad.reshape(8, -1, encoding.features_per_level)
    assert grad[:2].abs().sum() > 0 and grad[2:].abs().sum() == 0


def test_default_has_no_weighting(tiny_sequence, tmp_path):
    pipeline = _pipeline(tiny_sequence, tmp_path, pose_source="ground-truth", dense_prior="ground-truth")
    assert pipeline.model.level_weighting is None
    assert not field_hash_encoding(pipeline.model.field)._forward_hooks

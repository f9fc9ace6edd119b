"""The C++ hash encoding against nerfstudio's own torch code (the reference implementation)."""

from __future__ import annotations

import pytest
import torch
from nerfstudio.field_components.encodings import HashEncoding
from nerfstudio.field_components.spatial_distortions import SceneContraction

from nerfvo_method.contraction import FastSceneContraction
from nerfvo_method.hashgrid import extension
from nerfvo_method.hashgrid.encoding import CPUHashEncoding
from nerfvo_method.hashgrid.function import positions_gradient_only

CONFIGS = [  # (levels, log2 table size, features per level, max resolution)
    (16, 19, 2, 2048),  # nerfacto's field
    (8, 15, 2, 1024),  # the CPU profile's field
    (5, 17, 1, 256),  # nerfacto's proposal networks
    (3, 10, 4, 64),
]


@pytest.fixture(scope="module", autouse=True)
def built_extension():
    module = extension.load_extension()
    assert module is not None, "the C++ hash encoding did not build (scripts/install builds it; see the log)"
    return module


def _pair(levels, log2, features, max_res):
    torch.manual_seed(levels)
    kwargs = dict(num_levels=levels, log2_hashmap_size=log2, features_per_level=features, max_res=max_res)
    ref = HashEncoding(implementation="torch", **kwargs)
    ours = CPUHashEncoding(implementation="torch", **kwargs)
    with torch.no_grad():
        ref.hash_table.normal_()
    ours.load_state_dict(ref.state_dict())  # the same parameter names and shapes: checkpoints load either way
    return ref, ours


def _points(n=3000):
    x = torch.rand(n, 3)
    x[:20] = torch.floor(x[:20] * 16) / 16  # lattice points (ceil == floor)
    x[20:40] = x[20:40] * 1.2 - 0.1  # a little outside [0, 1]: negative coordinates hash too
    return x


@pytest.mark.parametrize("config", CONFIGS)
def test_forward_and_gradients_match_nerfstudio(config):
    ref, ours = _pair(*config)
    x = _points()
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    a, b = ref(xa), ours(xb)
    assert a.shape == b.shape == (len(x), ref.get_out_dim())
    torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(a)
    (a * g).sum().backward()
    (b * g).sum().backward()
    torch.testing.assert_close(ours.hash_table.grad, ref.hash_table.grad, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(xb.grad, xa.grad, rtol=1e-4, atol=1e-3 * xa.grad.abs().max().item())


@pytest.mark.parametrize("config", CONFIGS[1:3])
def test_second_order_through_the_position_gradient_matches_autograd(config):
    """A loss on d(density)/d(position), as the normal loss is, reaches the table as with nerfstudio's code."""
    ref, ours = _pair(*config)
    x = _points(1000)
    head = torch.randn(ref.get_out_dim())
    position_grads = []
    for encoding in (ref, ours):
        xx = x.clone().requires_grad_()
        density = torch.tanh(encoding(xx)) @ head
        (gradient,) = torch.autograd.grad(density.sum(), xx, create_graph=True)
        (gradient**2).sum().backward()
        position_grads.append(xx.grad)
    scale = ref.hash_table.grad.abs().max().item()
    torch.testing.assert_close(ours.hash_table.grad, ref.hash_table.grad, rtol=1e-4, atol=1e-5 * scale)
    # ... and the positions (the camera poses' path), mixed second derivatives of the interpolation included
    scale = position_grads[0].abs().max().item()
    torch.testing.assert_close(position_grads[1], position_grads[0], rtol=1e-3, atol=1e-4 * scale)


def test_positions_only_gradient_leaves_the_table_alone():
    _, ours = _pair(*CONFIGS[1])
    x = _points(500).requires_grad_()
    density = ours(x).sum(-1)
    with positions_gradient_only():
        (gradient,) = torch.autograd.grad(density.sum(), x, retain_graph=True)
    (reference,) = torch.autograd.grad(density.sum(), x)
    torch.testing.assert_close(gradient, reference)
    assert ours.hash_table.grad is None


def test_off_the_cpu_or_in_half_precision_it_is_nerfstudios_code(monkeypatch):
    ref, ours = _pair(*CONFIGS[3])
    x = _points(100).double()
    calls = []
    monkeypatch.setattr(HashEncoding, "pytorch_fwd", lambda self, t: calls.append(t.dtype) or torch.zeros(1))
    ours(x)
    assert calls == [torch.float64]


def test_disabled_build_falls_back_to_the_torch_path(monkeypatch):
    monkeypatch.setattr(extension.EXTENSION, "_state", {})
    monkeypatch.setenv(extension.DISABLE_ENV, "torch")
    assert extension.load_extension() is None
    ref, ours = _pair(*CONFIGS[3])
    x = _points(200)
    torch.testing.assert_close(ours(x), ref(x))


def test_fast_contraction_equals_nerfstudios():
    x = torch.randn(2000, 3) * 3
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    a = SceneContraction(order=float("inf"))(xa)
    b = FastSceneContraction(order=float("inf"))(xb)
    torch.testing.assert_close(b, a)
    g = torch.randn_like(a)
    (a * g).sum().backward()
    (b * g).sum().backward()
    torch.testing.assert_close(xb.grad, xa.grad)


def _train_loss(pipeline, ray_bundle, batch, step):
    import copy

    model = pipeline.model
    outputs = model(copy.deepcopy(ray_bundle))  # the camera optimizer adjusts the bundle in place
    metrics = model.get_metrics_dict(outputs, batch)
    return model.get_loss_dict(outputs, batch, metrics)


def test_short_training_reaches_the_same_loss_with_either_path(tiny_sequence, tmp_path):
    """On the same rays, the first iteration's loss and every parameter's gradient agree to float tolerance; after
    30 iterations (where sampling's discontinuities have amplified rounding differences) both have trained to a
    similar loss."""
    from nerfstudio.engine.optimizers import Optimizers

    from nerfvo_method.method import build_method
    from nerfvo_method.profiles import apply_cpu_profile

    pipelines, optimizers = {}, {}
    for fast in (False, True):
        config = build_method().config
        apply_cpu_profile(config)
        config.pipeline.datamanager.dataparser.data = tiny_sequence
        config.pipeline.datamanager.dataparser.pose_source = "ground-truth"
        config.pipeline.datamanager.dense.backend = "ground-truth"
        config.pipeline.datamanager.dataparser.run_dir = tmp_path / str(fast)
        config.pipeline.datamanager.train_num_rays_per_batch = 256
        config.pipeline.model.cpu_hash_encoding = fast
        torch.manual_seed(0)
        pipeline = config.pipeline.setup(device="cpu", test_mode="val")
        encodings = [m for m in pipeline.modules() if isinstance(m, HashEncoding)]
        assert len(encodings) == 3 and all(isinstance(m, CPUHashEncoding) == fast for m in encodings)
        pipeline.train()
        pipelines[fast] = pipeline
        optimizers[fast] = Optimizers(config.optimizers, pipeline.get_param_groups())
    for name, value in pipelines[False].state_dict().items():  # the same start (and the same parameter names)
        torch.testing.assert_close(pipelines[True].state_dict()[name], value)
    history = {False: [], True: []}
    first = {}
    for step in range(36):
        ray_bundle, batch = pipelines[False].datamanager.next_train(step)  # the same rays for both
        for fast, pipeline in pipelines.items():
            optimizers[fast].zero_grad_all()
            torch.manual_seed(100 + step)  # the same stratified samples
            if step >= 30:  # held out: the trained fields on rays they did not train on
                with torch.no_grad():
                    history[fast].append(float(_train_loss(pipeline, ray_bundle, batch, step)["rgb_loss"]))
                continue
            loss_dict = _train_loss(pipeline, ray_bundle, batch, step)
            loss = sum(loss_dict.values())
            loss.backward()
            if step == 0:
                first[fast] = (float(loss), {n: p.grad.clone() for n, p in pipeline.named_parameters()
                                             if p.grad is not None})
            optimizers[fast].optimizer_step_all()
            history[fast].append(float(loss_dict["rgb_loss"]))
    (loss_torch, grads_torch), (loss_ours, grads_ours) = first[False], first[True]
    assert loss_ours == pytest.approx(loss_torch, rel=1e-4)
    assert grads_ours.keys() == grads_torch.keys()
    for name, g in grads_torch.items():
        torch.testing.assert_close(grads_ours[name], g, rtol=1e-3, atol=1e-4 * float(g.abs().max()) + 1e-9)
    for fast in (False, True):
        assert history[fast][29] < 0.8 * history[fast][0]  # it trains
    held_out = {fast: sum(h[30:]) / 6 for fast, h in history.items()}
    assert abs(held_out[True] - held_out[False]) < 0.35 * held_out[False], held_out

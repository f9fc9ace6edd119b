"""The Omnidata DPT-Hybrid backend with checkpoints this test writes (the real weights cannot be downloaded here)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from nerfvo_method.dense.omnidata import DPTHybrid, OmnidataPredictor, load_network, read_state_dict
from nerfvo_method.dense.registry import dense_prior
from tracker.keyframe import Keyframe

OFFICIAL_KEYS = [  # names and shapes of the published DPT-Hybrid checkpoints
    ("pretrained.model.cls_token", (1, 1, 768)),
    ("pretrained.model.pos_embed", (1, 577, 768)),
    ("pretrained.model.patch_embed.backbone.stem.conv.weight", (64, 3, 7, 7)),
    ("pretrained.model.patch_embed.backbone.stages.0.blocks.0.conv1.weight", (64, 64, 1, 1)),
    ("pretrained.model.patch_embed.proj.weight", (768, 1024, 1, 1)),
    ("pretrained.model.blocks.11.attn.qkv.weight", (2304, 768)),
    ("pretrained.act_postprocess3.0.project.0.weight", (768, 1536)),
    ("pretrained.act_postprocess4.4.weight", (768, 768, 3, 3)),
    ("scratch.layer1_rn.weight", (256, 256, 3, 3)),
    ("scratch.layer2_rn.weight", (256, 512, 3, 3)),
    ("scratch.refinenet1.resConfUnit1.conv1.weight", (256, 256, 3, 3)),
    ("scratch.refinenet4.out_conv.weight", (256, 256, 1, 1)),
    ("scratch.output_conv.0.weight", (128, 256, 3, 3)),
    ("scratch.output_conv.4.weight", (1, 32, 1, 1)),
]


@pytest.fixture(scope="module")
def depth_checkpoints(tmp_path_factory):
    """The same random depth network written as a plain state dict (.pth) and as a Lightning checkpoint (.ckpt)."""
    torch.manual_seed(0)
    network = DPTHybrid(1).eval()
    with torch.no_grad():
        network.scratch.output_conv[4].bias.fill_(0.5)  # a positive output from a random network
    folder = tmp_path_factory.mktemp("omnidata")
    state = network.state_dict()
    torch.save(state, folder / "omnidata_depth_dpt_hybrid.pth")
    torch.save({"state_dict": {f"model.{k}": v for k, v in state.items()}, "epoch": 1},
               folder / "omnidata_dpt_depth_v2.ckpt")
    yield network, folder
    shutil.rmtree(folder, ignore_errors=True)  # (about 1 GB: not kept to the end of the test run)


def test_the_network_has_the_published_parameter_names_and_shapes(depth_checkpoints):
    network, _ = depth_checkpoints
    state = network.state_dict()
    for name, shape in OFFICIAL_KEYS:
        assert name in state, name
        assert tuple(state[name].shape) == shape, name


def test_both_checkpoint_layouts_load_to_the_same_network(depth_checkpoints):
    network, folder = depth_checkpoints
    x = torch.rand(1, 3, 384, 384)
    with torch.no_grad():
        expected = network(x)
        for name in ("omnidata_depth_dpt_hybrid.pth", "omnidata_dpt_depth_v2.ckpt"):
            loaded = load_network(folder / name, channels=1)
            torch.testing.assert_close(loaded(x), expected)
    assert expected.shape == (1, 1, 384, 384) and expected.min() >= 0


def test_a_wrong_or_missing_checkpoint_is_a_clear_error(depth_checkpoints, tmp_path):
    _, folder = depth_checkpoints
    with pytest.raises(ValueError, match="omnidata_depth_dpt_hybrid.pth: not an Omnidata DPT-Hybrid checkpoint"):
        load_network(folder / "omnidata_depth_dpt_hybrid.pth", channels=3)  # a depth file as the normal network
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        read_state_dict(tmp_path / "absent.ckpt")


def test_omnidata_prior_is_aligned_to_the_patch_depths(depth_checkpoints):
    _, folder = depth_checkpoints
    predictor = OmnidataPredictor(folder / "omnidata_dpt_depth_v2.ckpt")
    rng = np.random.default_rng(0)
    h, w = 48, 64
    image = (rng.random((h, w, 3)) * 255).astype(np.uint8)
    uv = np.stack([rng.uniform(4, w - 4, 60), rng.uniform(4, h - 4, 60)], 1)
    patch_depth = rng.uniform(1.5, 2.5, 60)
    view = Keyframe(0, 0.0, image, np.array([50.0, 50.0, w / 2, h / 2]), np.eye(4), uv, patch_depth)
    prior = dense_prior("omnidata", view, [], omnidata=predictor)
    assert prior.depth.shape == (h, w) and prior.normal.shape == (h, w, 3)
    confident = prior.depth[prior.depth_confidence]
    assert confident.size > 0.5 * h * w
    # the paper's equation 4 matches the mean and spread of the patch depths
    assert np.mean(confident) == pytest.approx(np.mean(patch_depth), rel=0.25)

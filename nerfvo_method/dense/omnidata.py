"""Omnidata's DPT-Hybrid networks (the paper's depth and normal priors), built here and loaded from checkpoint files
the user supplies; nothing is downloaded.

The architecture is DPT (Ranftl et al. 2021) with the ViT-Hybrid backbone (timm's `vit_base_r50_s16_384`: a
ResNet-50 stem and two stages, then 12 transformer blocks), the "project" readout, reassembly of the ResNet stages 0-1
and transformer blocks 8 and 11, four fusion blocks of 256 channels and a head of 1 (depth) or 3 (normals) channels.
Parameter names follow the published Omnidata checkpoints: `pretrained.model.*` (timm), `pretrained.act_postprocess{3,4}.*`,
`scratch.layer{1..4}_rn`, `scratch.refinenet{1..4}.*`, `scratch.output_conv.*`; files may hold that state dict itself
(the Hugging Face `.pth` files) or a Lightning checkpoint whose `state_dict` prefixes the names with `model.` (the
Zenodo `.ckpt` files). Not checked against the real files here (they cannot be downloaded on this machine).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

LOG = logging.getLogger(__name__)
INPUT_SIZE = 384
HOOKS = (8, 11)
"""Transformer blocks whose tokens are reassembled (the ResNet stages 0 and 1 give the two finer levels)."""


class _ProjectReadout(nn.Module):
    """Each patch token concatenated with the class token, projected back to the token width."""

    def __init__(self, width: int):
        super().__init__()
        self.project = nn.Sequential(nn.Linear(2 * width, width), nn.GELU())

    def forward(self, tokens: Float[Tensor, "B 1+P C"]) -> Float[Tensor, "B P C"]:
        patches = tokens[:, 1:]
        return self.project(torch.cat([patches, tokens[:, :1].expand_as(patches)], dim=-1))


class _Transpose(nn.Module):
    def forward(self, x):
        return x.transpose(1, 2)


def _reassemble(width: int, out: int, grid: int, downsample: bool) -> nn.Sequential:
    layers = [_ProjectReadout(width), _Transpose(), nn.Unflatten(2, (grid, grid)), nn.Conv2d(width, out, 1)]
    if downsample:
        layers.append(nn.Conv2d(out, out, 3, stride=2, padding=1))
    return nn.Sequential(*layers)


class _ResidualConvUnit(nn.Module):
    def __init__(self, features: int):
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x):
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class _FusionBlock(nn.Module):
    def __init__(self, features: int):
        super().__init__()
        self.resConfUnit1 = _ResidualConvUnit(features)
        self.resConfUnit2 = _ResidualConvUnit(features)
        self.out_conv = nn.Conv2d(features, features, 1)

    def forward(self, x, skip: Optional[Tensor] = None):
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        return self.out_conv(x)


class _Upsample(nn.Module):
    def forward(self, x):
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


class DPTHybrid(nn.Module):
    """(B, 3, 384, 384) -> (B, channels, 384, 384), non-negative."""

    def __init__(self, channels: int = 1, features: int = 256):
        super().__init__()
        import timm

        self.channels = channels
        self.pretrained = nn.Module()
        self.pretrained.model = timm.create_model("vit_base_r50_s16_384", pretrained=False)
        width, grid = 768, INPUT_SIZE // 16
        self.pretrained.act_postprocess1 = nn.Sequential(nn.Identity(), nn.Identity(), nn.Identity())
        self.pretrained.act_postprocess2 = nn.Sequential(nn.Identity(), nn.Identity(), nn.Identity())
        self.pretrained.act_postprocess3 = _reassemble(width, 768, grid, downsample=False)
        self.pretrained.act_postprocess4 = _reassemble(width, 768, grid, downsample=True)
        self.scratch = nn.Module()
        for i, c in enumerate((256, 512, 768, 768), start=1):
            setattr(self.scratch, f"layer{i}_rn", nn.Conv2d(c, features, 3, padding=1, bias=False))
        for i in range(1, 5):
            setattr(self.scratch, f"refinenet{i}", _FusionBlock(features))
        self.scratch.output_conv = nn.Sequential(
            nn.Conv2d(features, features // 2, 3, padding=1), _Upsample(), nn.Conv2d(features // 2, 32, 3, padding=1),
            nn.ReLU(), nn.Conv2d(32, channels, 1), nn.ReLU(), nn.Identity(),
        )

    def _encode(self, x: Tensor) -> list[Tensor]:
        vit = self.pretrained.model
        backbone = vit.patch_embed.backbone
        y = backbone.stem(x)
        stage0 = backbone.stages[0](y)
        stage1 = backbone.stages[1](stage0)
        y = backbone.norm(backbone.stages[2](stage1))
        tokens = vit.patch_embed.proj(y).flatten(2).transpose(1, 2)
        tokens = torch.cat([vit.cls_token.expand(len(x), -1, -1), tokens], dim=1) + vit.pos_embed
        tokens = vit.pos_drop(tokens)
        kept = {}
        for i, block in enumerate(vit.blocks):
            tokens = block(tokens)
            if i in HOOKS:
                kept[i] = tokens
        return [stage0, stage1, self.pretrained.act_postprocess3(kept[HOOKS[0]]),
                self.pretrained.act_postprocess4(kept[HOOKS[1]])]

    def forward(self, x: Float[Tensor, "B 3 384 384"]) -> Float[Tensor, "B C 384 384"]:
        l1, l2, l3, l4 = self._encode(x)
        s = self.scratch
        path = s.refinenet4(s.layer4_rn(l4))
        path = s.refinenet3(path, s.layer3_rn(l3))
        path = s.refinenet2(path, s.layer2_rn(l2))
        path = s.refinenet1(path, s.layer1_rn(l1))
        return s.output_conv(path)


def read_state_dict(path: Path) -> dict:
    """A state dict from an Omnidata checkpoint file (plain, or Lightning's with `model.`-prefixed names)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: Omnidata checkpoint not found (nothing is downloaded; give the file's path)")
    data = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(data, dict) and "state_dict" in data:
        data = data["state_dict"]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a state dict")
    if all(k.startswith("model.") for k in data):
        data = {k[len("model.") :]: v for k, v in data.items()}
    return data


def load_network(path: Path, channels: int) -> DPTHybrid:
    network = DPTHybrid(channels)
    state = read_state_dict(path)
    expected = network.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    wrong = [k for k in expected if k in state and tuple(state[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or wrong:
        raise ValueError(f"{path}: not an Omnidata DPT-Hybrid checkpoint with {channels} output channel(s) "
                         f"(missing {missing[:3]}, unexpected {unexpected[:3]}, other shapes {wrong[:3]})")
    network.load_state_dict(state)
    return network.eval()


class OmnidataPredictor:
    """Depth (affine-invariant, to be aligned to the patch depths) and camera-frame normals of an image."""

    _cache: dict = {}
    _lock = threading.Lock()

    def __init__(self, depth_checkpoint: Path, normal_checkpoint: Optional[Path] = None, device: str = "cpu"):
        self.device = device
        with self._lock:
            self.depth = self._get(depth_checkpoint, 1)
            self.normal = self._get(normal_checkpoint, 3) if normal_checkpoint is not None else None

    def _get(self, path: Path, channels: int) -> DPTHybrid:
        key = (str(Path(path).resolve()), channels, self.device)
        if key not in self._cache:
            LOG.info("loading Omnidata %s network from %s", "depth" if channels == 1 else "normal", path)
            self._cache[key] = load_network(path, channels).to(self.device)
        return self._cache[key]

    @torch.no_grad()
    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """(H, W, 3) uint8 RGB -> depth (H, W) in [0, 1] (relative) and unit normals (H, W, 3) in OpenCV camera
        axes (or None without a normal network). The image is resized to 384x384 as the published systems do."""
        h, w = image.shape[:2]
        x = torch.from_numpy(image).float().permute(2, 0, 1)[None].to(self.device) / 255.0
        x = F.interpolate(x, size=(INPUT_SIZE, INPUT_SIZE), mode="bilinear", align_corners=False)
        depth = self.depth((x - 0.5) / 0.5).clamp(0, 1)  # the depth network takes images normalised to [-1, 1]
        depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False)[0, 0].cpu().numpy()
        normal = None
        if self.normal is not None:
            n = self.normal(x).clamp(0, 1) * 2 - 1
            n = F.interpolate(n, size=(h, w), mode="bilinear", align_corners=False)[0].permute(1, 2, 0)
            normal = F.normalize(n, dim=-1).cpu().numpy()
        return depth.astype(np.float32), None if normal is None else normal.astype(np.float32)

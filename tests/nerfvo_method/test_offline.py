from __future__ import annotations

import subprocess
import sys

import numpy as np
import torch

from nerfvo_method.offline import UnavailableLPIPS, alexnet_weights_path, make_lpips


def test_lpips_without_local_weights_is_unavailable_not_a_download(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    torch.hub.set_dir(str(tmp_path / "hub"))
    try:
        assert not alexnet_weights_path().exists()
        lpips = make_lpips(normalize=True)
        assert isinstance(lpips, UnavailableLPIPS)
        assert torch.isnan(lpips(torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8)))
    finally:
        torch.hub.set_dir(str(tmp_path / "unused"))


def test_checkpoints_with_numpy_scalars_load_with_weights_only(tmp_path):
    # torch >= 2.6 refuses numpy scalars under weights_only=True unless they are registered; run in a fresh
    # process so that the registration of this test session does not leak in.
    path = tmp_path / "ckpt.pt"
    torch.save({"step": np.int64(3), "value": np.float64(0.5), "w": torch.ones(2)}, path)
    code = (
        "import torch, sys\n"
        f"path = {str(path)!r}\n"
        "try:\n    torch.load(path, weights_only=True); before = 'ok'\n"
        "except Exception:\n    before = 'refused'\n"
        "from nerfvo_method.offline import allow_nerfstudio_checkpoints\n"
        "allow_nerfstudio_checkpoints()\n"
        "state = torch.load(path, weights_only=True)\n"
        "print(before, int(state['step']), float(state['value']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[1:] == ["3", "0.5"]
    if torch.__version__ >= "2.6":
        assert out[0] == "refused"

"""The dense-prior registry: the command line's choices are the registered backends, each backend's declared needs
are what the dense stage and its factory act on, and a new backend needs no change elsewhere."""

from __future__ import annotations

import typing
from dataclasses import replace

import numpy as np
import pytest

from dataparsers.stream import DataError
from nerfvo_method.dense import registry
from nerfvo_method.dense.backend import PriorBackend
from nerfvo_method.dense.priors import DensePrior
from nerfvo_method.dense.stage import DenseStage, DenseStageConfig, make_dense_stage
from tracker.events import KeyframeEvent

H, W = 6, 8


def _event(k: int) -> KeyframeEvent:
    pose = np.eye(4)
    pose[2, 3] = k
    return KeyframeEvent(k, float(k), np.zeros((H, W, 3), np.uint8), np.array([8.0, 8.0, 4.0, 3.0]), pose,
                         np.array([[4.0, 3.0]]), np.array([2.0]), window_frame_indices=np.array([k]),
                         window_world_from_cam=pose[None])


def test_the_command_line_choices_are_the_registered_backends():
    choices = typing.get_args(typing.get_type_hints(DenseStageConfig)["backend"])
    assert choices == ("auto", *registry.BACKENDS)
    assert set(registry.BACKENDS) == {"mvs", "omnidata", "sparse", "ground-truth", "none"}
    assert registry.BACKENDS["mvs"].needs_neighbours and not registry.BACKENDS["sparse"].needs_neighbours
    assert registry.BACKENDS["omnidata"].default_alignment == "gaussian"
    with pytest.raises(ValueError, match="known: mvs, omnidata"):
        registry.backend("colmap")


def test_a_new_backend_is_one_registration(monkeypatch):
    """A backend that needs neighbours makes the stage wait for them; its compute function gives the prior."""
    calls = []

    def compute(keyframe, inputs):
        calls.append((keyframe.frame_index, [n.frame_index for n in inputs.neighbours], inputs.alignment))
        depth = np.full((H, W), 7.0, np.float32)
        ok = np.ones((H, W), bool)
        return DensePrior(depth, ok, np.zeros((H, W, 3), np.float32), ~ok)

    monkeypatch.setitem(registry.BACKENDS, "flat", PriorBackend(name="flat", compute=compute, needs_neighbours=True,
                                                                default_alignment="min-max"))
    stage = DenseStage(DenseStageConfig(backend="flat", neighbours=2))
    assert stage.lookahead == 1
    stage.add(_event(0))
    assert stage.ready() == []  # waits for one newer keyframe
    stage.add(_event(5))
    assert stage.ready() == [0]
    prior = stage.prior(0)
    assert calls == [(0, [5], "min-max")] and np.all(prior.depth == 7.0)


def test_the_factory_checks_what_a_backend_needs(tiny_sequence, caplog):
    from dataparsers.detect import open_stream

    stream = open_stream(tiny_sequence)
    with pytest.raises(DataError, match="needs the tracker's patches"):
        make_dense_stage(DenseStageConfig(backend="mvs"), stream, fixed_poses=True)
    with pytest.raises(DataError, match="omnidata-depth-checkpoint"):
        make_dense_stage(DenseStageConfig(backend="omnidata"), stream, fixed_poses=False)
    assert make_dense_stage(DenseStageConfig(), stream, fixed_poses=True).backend.name == "none"
    assert make_dense_stage(DenseStageConfig(), stream, fixed_poses=False).backend.name == "mvs"
    metric = make_dense_stage(DenseStageConfig(backend="ground-truth"), stream, fixed_poses=True, metric_poses=True)
    assert metric.config.alignment == "none"  # metric depth for metric poses
    with pytest.raises(DataError, match="alignment is to the tracker's patch depths"):  # a trajectory file's poses
        make_dense_stage(DenseStageConfig(backend="ground-truth"), stream, fixed_poses=True)
    with pytest.raises(DataError, match="'gaussian' alignment"):
        make_dense_stage(DenseStageConfig(backend="ground-truth", alignment="gaussian"), stream, fixed_poses=True,
                         metric_poses=True)
    with caplog.at_level("WARNING"):
        scaled = make_dense_stage(DenseStageConfig(backend="ground-truth"), stream, fixed_poses=False)
    assert scaled.config.alignment is None  # the backend's default, least squares
    assert "the 'ground-truth' dense prior is an oracle" in caplog.text
    no_depth = replace(stream, records=[replace(r, depth_path=None) for r in stream.records])
    with pytest.raises(DataError, match="no ground-truth depth"):
        make_dense_stage(DenseStageConfig(backend="ground-truth"), no_depth, fixed_poses=True)

"""The generalisation suite's split and its rotation error (no tracking here: the suite itself is a benchmark)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.track_suite import generated_cases, holds_a_word, rotation_error_deg, tracked  # noqa: E402
from dataparsers.synthetic.render import handheld_path  # noqa: E402


def test_each_variation_is_in_both_halves_with_rooms_of_its_own(tmp_path):
    cases = generated_cases(tmp_path)
    tuning = [c for c in cases if c.half == "tuning"]
    validation = [c for c in cases if c.half == "validation"]
    assert len(tuning) == len(validation) == 14
    assert [c.variation for c in tuning] == [c.variation for c in validation]
    assert not {c.seed for c in tuning} & {c.seed for c in validation}
    assert not {c.seed for c in cases} & {0, 1, 2}  # not the rooms of track_benchmark.py
    assert {c.variation.motion for c in tuning} == {"handheld", "rotation", "forward"}
    assert {c.variation.texture for c in tuning} == {"procedural", "smooth", "photos"}


def test_the_rotation_error_needs_no_alignment_and_sees_a_degree():
    gt = handheld_path(50, 3)
    turned = gt.copy()
    world = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    turned[:, :3, :3] = world @ gt[:, :3, :3]  # the same trajectory in another world frame
    assert rotation_error_deg(turned, gt) < 1e-5
    off = gt.copy()
    off[10:, :3, :3] = gt[10:, :3, :3] @ cv2.Rodrigues(np.array([0.0, np.radians(1.0), 0.0]))[0]
    assert abs(rotation_error_deg(off, gt) - np.sqrt(40 / 50)) < 1e-3  # 1 degree on 40 of 50 frames


def test_a_turn_on_the_spot_is_judged_by_its_rotation():
    assert tracked(dict(length_m=2.0, percent=1.5, rotation_deg=9.0))
    assert not tracked(dict(length_m=2.0, percent=2.5, rotation_deg=0.1))
    assert tracked(dict(length_m=0.03, percent=4.0, rotation_deg=0.5))
    assert not tracked(dict(length_m=0.03, percent=1.0, rotation_deg=1.5))


def test_only_keeps_the_sequences_named_by_a_word(tmp_path):
    names = [c.name for c in generated_cases(tmp_path)] + ["KITTI snippet 1 (51 frames)"]
    kept = [n for n in names if holds_a_word(n, ["forward", "KITTI"])]
    assert len(kept) == 5 and all("forward" in n or "KITTI" in n for n in kept)
    assert [n for n in names if holds_a_word(n, None)] == names

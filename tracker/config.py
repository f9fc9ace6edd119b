"""Tracker configuration (DPVO's defaults unless a field says otherwise; why each differs: docs/decisions.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional


@dataclass(frozen=True)
class TrackerConfig:
    """Sparse patch visual odometry settings."""

    patches_per_frame: int = 96
    """Patches per frame (M)."""
    max_pixels: int = 320 * 240
    """Frames with more pixels than this are tracked downscaled to about this many (the pixel settings are tuned at
    320x240); 0: the input size."""
    patch_size: int = 3
    """Side of each square patch (pixels)."""
    patch_selection: Literal["random", "gradient"] = "gradient"
    """'random' patch centres, or 'gradient': the M of 3M candidates with the largest image gradient."""
    min_texture_isotropy: float = 0.05
    """'gradient' selection avoids candidates whose structure tensor's eigenvalue ratio is below this (edges and
    stripes, along which a patch slides); 0: off."""
    patch_lifetime: int = 25
    """Patches of the last r frames connect to each new frame (r; DPVO 13, NeRF-VO 15)."""
    removal_window: int = 26
    """Frames kept in the patch graph; older ones leave it with their final pose (DPVO 22, NeRF-VO 28)."""
    optimization_window: int = 10
    """Poses of the last frames that bundle adjustment optimises; older ones are fixed."""
    keyframe_index: int = 4
    """The frame this many back is tested for removal."""
    keyframe_threshold: float = 8.0
    """Mean flow (pixels at 1/4 of the input resolution) below which that frame is removed (NeRF-VO's 8; DPVO 15)."""
    backward_edges: int = 6
    """The new frame's patches connect to this many previous frames (DPVO: the whole lifetime)."""
    motion_damping: float = 0.5
    """Damping of the constant-velocity motion model that predicts each new pose (1: the full last motion)."""
    init_frames: int = 8
    """Frames collected (with enough motion) before initialisation."""
    init_flow_px: float = 0.0
    """Initialisation starts sooner, from 3 frames on, once the first frame's patches found in the newest frame have
    moved this far there (median, pixels; 32 suits fast starts); 0, the default: always `init_frames`."""
    init_rotation_start: bool = True
    """Before initialisation, each new frame starts turned from the previous one by the rotation that fits their
    matches, so that the older initial frames' patches are found under fast rotation; False: DPVO's flat start."""
    init_patience: int = 300
    """Frames to wait for the motion and texture that initialisation needs before tracking stops with the reason
    (0: wait to the end of the sequence)."""
    motion_probe_px: float = 2.0
    """Before initialisation, a frame whose median flow to the last accepted frame is below this (pixels) is skipped."""
    init_two_view_gain: float = 0.1
    """Initialisation keeps a two-view start (essential matrix) over DPVO's flat depths where its cost is lower by
    this fraction."""
    init_iterations: int = 12
    """Bundle adjustment iterations at initialisation and at the end."""
    iterations: int = 2
    """Bundle adjustment iterations per frame."""
    newest_pose_iterations: int = 3
    """Gauss-Newton iterations that place each new frame from its correspondences alone before the window's bundle
    adjustment (0: none; the window starts from the motion model's prediction)."""
    klt_window: int = 15
    """Lucas-Kanade window side (pixels)."""
    klt_levels: int = 3
    """Pyramid levels above the base image for Lucas-Kanade."""
    klt_backward_levels: int = 0
    """Pyramid levels above the base image for the forward-backward check (0: the base image only)."""
    klt_guided_levels: Optional[int] = 0
    """Guided measurement: the older frames' patches start from reprojections corrected by the newest pair's
    homography, with this many pyramid levels; None: every pair with the full pyramid."""
    klt_guided_fit_px: float = 1.0
    """The guided homography is used where it fits 90 % of the newest pair's weighted matches within this (pixels)."""
    klt_pose_guided_share: float = 0.0
    """> 0: where the homography does not fit (parallax), the new frame's pose placed from the newest pair's matches
    guides the older pairs if it brings this share of them within `klt_guided_fit_px` (0.75 suits streets); 0: off."""
    klt_smooth_sigma: float = 1.0
    """Lucas-Kanade and patch selection see each grey frame blurred by a Gaussian of this many pixels at the tracking
    size (the brightness fit sees it unblurred); 0: the grey frame as it is."""
    klt_highpass_sigma: float = 0.0
    """> 0: Lucas-Kanade and patch selection see each frame minus its Gaussian blur of this many pixels at the
    tracking size (against exposure, vignetting and lighting changes); 0: the grey frame."""
    klt_brightness: bool = True
    """Lucas-Kanade compares each pair of frames at one exposure: a gain and an offset per pair, fitted at the patches'
    reprojections (against auto-exposure); False: the frames as they are."""
    klt_kernel: bool = True
    """Lucas-Kanade in the C++ kernel over pyramids built once per frame, where it builds (the same iteration as
    OpenCV's); False: OpenCV's calls, which rebuild both frames' pyramids for every pair."""
    klt_warp: bool = True
    """With the kernel, each Lucas-Kanade window is warped by its patch's predicted change of scale and turn (the
    reprojection's Jacobian, the patch facing its camera); False: translated windows, as OpenCV's."""
    forward_backward_px: float = 1.0
    """A correspondence whose forward-backward error exceeds this (pixels) gets no weight."""
    pose_damping: float = 1.0
    """Constant Levenberg damping added to the reduced pose system's diagonal."""
    huber_px: float = 1.0
    """Huber threshold on reprojection residuals (pixels)."""
    outlier_px: float = 3.0
    """After initialisation, bundle adjustment leaves out edges whose reprojection lies farther than this (pixels)
    from their correspondence; 0: every edge."""
    min_good_edges: int = 24
    """Fewer weighted correspondences than this into a new frame means tracking is lost for it."""
    max_lost_frames: int = 8
    """After this many consecutive lost frames the tracker re-initialises."""
    global_iterations: int = 0
    """Gauss-Newton steps of a bundle adjustment over the whole sequence when it ends (every frame that was in the
    window, every correspondence; the last `global_frames` of them); 0: none."""
    global_frames: int = 2000
    """The whole-sequence bundle adjustment covers at most the last this many frames (memory: about 30 kB a frame);
    earlier frames keep the window's poses."""
    seed: int = 0
    """Seed of the random patch selection."""

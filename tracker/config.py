"""Tracker configuration (DPVO's defaults)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional


@dataclass(frozen=True)
class TrackerConfig:
    """Sparse patch visual odometry settings. Defaults are DPVO's unless said otherwise."""

    patches_per_frame: int = 96
    """Patches per frame (M)."""
    max_pixels: Optional[int] = None
    """Frames with more pixels than this are tracked downscaled to about this many (events still carry the input
    image, intrinsics and patch coordinates at its size); 0: always at the input size; None: the dataset's
    convention (`FrameStream.tracking_pixels`: 320x240 for 7-Scenes, TUM and ScanNet as NeRF-VO, else the input
    size). The 7-Scenes frames at their 640x480 gave 27.9 cm ATE at 17.7 fps, at 320x240 3.3 cm; the KITTI snippet
    at its 1226x370 4.0 cm, downscaled to 795x240 13.8 cm and to 504x152 61 cm."""
    patch_size: int = 3
    """Side of each square patch in pixels."""
    patch_selection: Literal["random", "gradient"] = "gradient"
    """'random' patch centres, or 'gradient': draw 3M candidates and keep the M with the largest image gradient."""
    min_texture_isotropy: float = 0.05
    """'gradient' selection takes a candidate whose structure tensor over the Lucas-Kanade window has an eigenvalue
    ratio below this only when too few others remain: edges and stripes (a striped carpet on 7-Scenes) let a patch
    slide along them, which biases the poses (ATE on the 7-Scenes frames 0.30 m without this, 0.05 m with it).
    0 turns it off."""
    patch_lifetime: int = 25
    """Patches of the last r frames connect to each new frame (r; DPVO 13, NeRF-VO 15). Lucas-Kanade is not run for
    patches whose start lies outside the new frame (`KLTOperator.outside_margin`), so older frames cost little once
    they no longer see it, and while they do their edges hold the scale over longer baselines. With the removal
    window 26 (below), 25 against 18 / 22 (session 19, tracker seeds 0-6 on the 7-Scenes frames, with the guided
    measurement): 2.32 / 2.20 / 2.17 / 2.16 / 2.19 / 2.23 / 2.16 cm (mean 2.20) against 2.57 / 2.39 / 2.22 / 2.16 /
    2.21 / 2.47 / 2.28 (mean 2.33), at 34-36 against 38-39 fps; 21 / 22: mean 2.27 (seed 0 2.41), 21 / 26: 2.25
    (2.33), 27 / 28 (NeRF-VO's removal window): 2.20 (2.31). The synthetic rooms the same (tracker seeds 0-2; their
    old keyframes have left the view); the KITTI snippet (`nerfvo-track ../shared/data/kitti-snippet-1 --gt
    --tracker.seed S`) 5.09 / 6.99 / 8.82 against 4.72 / 7.22 / 9.19 cm (seeds 0-2). Session 15, without the guided
    measurement: 18 against 13 2.51 against 3.09 (mean of seeds 0-6); 22 / 26 then 2.68 / 2.32 / 2.47 (seeds 0-2)."""
    removal_window: int = 26
    """Frames (keyframes) kept in the patch graph; older ones leave it with their final pose (DPVO 22, NeRF-VO 28;
    26 for the patch lifetime of 25, see there)."""
    optimization_window: int = 10
    """Poses of the last frames that bundle adjustment optimises; older ones are fixed."""
    keyframe_index: int = 4
    """The frame this many back is tested for removal."""
    keyframe_threshold: float = 8.0
    """Mean flow (pixels at 1/4 of the input resolution, as DPVO's) below which that frame is removed. 8 is NeRF-VO's
    value for Replica and 7-Scenes at 320x240 (DPVO's default, 15, is NeRF-VO's for TUM)."""
    backward_edges: int = 6
    """The new frame's patches connect to this many previous frames (DPVO: the whole lifetime, 13). Old patches always
    connect to the new frame. 6 measured better than 13 on two of the benchmark's three rooms (on the third within
    1 mm) and as good on 7-Scenes (ATE, two tracker seeds each), with a quarter fewer Lucas-Kanade calls per frame."""
    motion_damping: float = 0.5
    """Damping of the constant-velocity motion model that starts each new pose."""
    init_frames: int = 8
    """Frames collected (with enough motion) before initialisation."""
    motion_probe_px: float = 2.0
    """Before initialisation, a frame whose median flow to the last accepted frame is below this is skipped."""
    init_two_view_gain: float = 0.1
    """Initialisation runs bundle adjustment from flat depths (DPVO's start) and from a two-view estimate (essential
    matrix, triangulated depths); the second is kept where its cost is lower by this fraction. Where both reach the
    same minimum (7-Scenes: cost 341.1 from each) DPVO's start stays; the flat start's local minimum on the seed-2
    room cost 467 against 352."""
    init_iterations: int = 12
    """Bundle adjustment iterations at initialisation and at the end."""
    iterations: int = 2
    """Bundle adjustment iterations per frame."""
    klt_window: int = 15
    """Lucas-Kanade window side in pixels."""
    klt_levels: int = 3
    """Pyramid levels above the base image for Lucas-Kanade."""
    klt_backward_levels: int = 0
    """Pyramid levels above the base image for the forward-backward check, which starts at the patch centre itself.
    Each OpenCV call builds its two pyramids anew, so 0 (the base image only) tracks about a quarter faster than 3;
    ATE 0 against 3 (tracker seeds 0 / 1 / 2): seed-0 room 0.52 / 0.68 / 0.41 against 0.49 / 1.06 / 0.39 cm, seed 1
    0.25 / 0.32 / 0.24 against 0.26 / 0.34 / 0.41, seed 2 0.32 / 0.34 / 0.35 against 0.43 / 0.35 / 0.29; 7-Scenes
    (tracker seeds 0-6, with its high-pass prefilter) 2.79-3.23 against 2.72-3.50 cm; the KITTI snippet 4.67 / 7.03 /
    6.98 against 3.97 / 3.62 / 7.76 cm."""
    klt_guided_levels: Optional[int] = 0
    """Not None: each frame after initialisation is measured in two stages: the newest pair (the previous frame's
    patches into the new frame) with the full pyramid; a homography fitted from its reprojections to its matches
    (what the motion model's pose error does to the image where that error is a rotation); then the older frames'
    patches from their reprojections moved by it, with this many pyramid levels above the base image. The new
    frame's own patches (their depths not known yet) keep the full pyramid, and a frame whose homography misses
    (`klt_guided_fit_px`) is measured as with None. None: every pair with the full pyramid from the motion model's
    reprojections. Started within a pixel or so of their match, the older patches need no coarse levels, which on a
    repetitive texture (7-Scenes' striped carpet) can pull a track into the wrong stripe. 0 against None, tracker
    seeds 0-6 on 7-Scenes: 2.57 / 2.39 / 2.22 / 2.16 / 2.21 / 2.47 / 2.28 cm (mean 2.33) against 2.66 / 2.38 / 2.75 /
    2.18 / 2.22 / 2.69 / 2.72 (2.51); 1 level: mean 2.39. Seeds 0-2 on the synthetic rooms: seed 0 0.56 / 0.58 / 0.40
    against 0.52 / 0.68 / 0.41 cm, seed 1 0.28 / 0.29 / 0.24 against 0.25 / 0.32 / 0.24, seed 2 0.30 / 0.43 / 0.26
    against 0.32 / 0.34 / 0.35. Guided: 363 of 371 frames on 7-Scenes, 291 of 292 on the seed-0 room, none on the
    KITTI snippet's fast forward motion (its trajectory is the same as with None). A pose-only PnP correction of the
    new frame from the newest pair in place of the homography lost the KITTI snippet (2-6 m)."""
    klt_guided_fit_px: float = 1.0
    """The guided stage's homography is used where it fits 90 % of the newest pair's weighted matches within this
    (pixels)."""
    klt_highpass_sigma: Optional[float] = None
    """> 0: Lucas-Kanade and patch selection see each frame minus its Gaussian blur of this many pixels (at the
    working size), which removes slow brightness changes of a real camera (auto-exposure, vignetting); 0: the grey
    frame; None: the dataset's convention (`FrameStream.tracking_highpass_sigma`: 16 for 7-Scenes, else 0). On the
    7-Scenes frames (tracker seeds 0-6) 16 gave 2.72-3.50 cm against 3.06-7.29 (mean 3.04 against 4.47); on the
    synthetic rooms, which have no such changes, it was worse (seed 0 0.74 / 1.35 / 0.66 cm against 0.49 / 1.06 /
    0.39), as on the KITTI snippet at its 1226x370 (4.20 / 4.86 / 11.34 against 3.97 / 3.62 / 7.76); 8 lost the
    seed-1 room (23-31 cm)."""
    forward_backward_px: float = 1.0
    """A correspondence whose forward-backward error exceeds this gets no weight."""
    pose_damping: float = 1.0
    """Constant Levenberg damping added to the reduced pose system's diagonal (DPVO: 1.0)."""
    huber_px: float = 1.0
    """Huber threshold on reprojection residuals (pixels). 1 against 2 (three tracker seeds each, 300-frame rooms and
    the 7-Scenes frames): seed 0 0.61-0.73 against 0.83-0.86 cm, seed 1 0.41-0.56 against 0.58-0.75, seed 2
    1.28-1.69 against 2.15-5.26, 7-Scenes 3.06-4.71 against 3.42-4.73; 0.5 was better on seeds 1 and 2 but worse on
    seed 0 (up to 1.04 cm) and 7-Scenes (3.3-4.7)."""
    outlier_px: float = 3.0
    """After initialisation, each bundle adjustment leaves out the edges whose reprojection at its start lies farther
    than this (pixels) from their correspondence; every edge is tested again at the next frame's. Lucas-Kanade
    locks onto a wrong match that passes its forward-backward check (12 px off on the seed-2 room's last frames, where
    7 % of the weighted edges were over 3 px off), and Huber weights bound but keep their pull. ATE with 3 against
    0 (tracker seeds 0 / 1 / 2): seed-0 room 0.49 / 1.06 / 0.39 against 0.73 / 0.58 / 0.61 cm, seed 1 0.26 / 0.34 /
    0.41 against 0.45 / 0.41 / 0.56, seed 2 0.43 / 0.35 / 0.29 against 1.58 / 1.69 / 1.28, 7-Scenes 3.32 / 4.10 /
    4.24 against 3.40 / 4.71 / 3.06; 2 px lost 7-Scenes (up to 47 cm), 5 px was worse on seed 2 and 7-Scenes.
    0: every edge."""
    min_good_edges: int = 24
    """Fewer weighted correspondences than this into a new frame means tracking is lost for it."""
    max_lost_frames: int = 8
    """After this many consecutive lost frames the tracker re-initialises."""
    seed: int = 0
    """Seed of the random patch selection."""

"""`nerfvo-export-dataset --load-config RUN/config.yml --output-dir OUT`: a run as a nerfstudio dataset, so that any
nerfstudio method trains from nerfvo's poses (`ns-train nerfacto --data OUT`).

    OUT/transforms.json        PINHOLE intrinsics, one frame per keyframe (or per tracked frame): file_path,
                               transform_matrix (camera-to-world, nerfstudio's OpenGL axes, the tracker's world and
                               scale, turned to the scene's planes: manhattan.py), depth_file_path where every
                               frame has a dense prior; applied_transform (that turn: dataset world from the
                               tracker's), orientation_override "none" (nerfstudio keeps the turn); ply_file_path
    OUT/images/frame_NNNNNN.jpg  the images (NNNNNN: the stream position), JPEG where the input frames are JPEG files
                               (copied where the frames are the files' pixels, as ns-process-data copies them), else
                               PNG; images_2/, images_4/ at 1/2 and 1/4 size
    OUT/depth/frame_NNNNNN.png   the dense prior's z-depth, uint16 in thousandths of the tracker's unit; depths_2/,
                               depths_4/ subsampled
    OUT/sparse_pc.ply          the tracker's patches, in the world, coloured from their keyframes
"""

from __future__ import annotations

import json
import logging
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator, Literal, Mapping, Optional, Sequence

import cv2
import numpy as np
import tyro

from nerfvo_method.conventions import opencv_to_nerfstudio
from nerfvo_method.dataset_images import (DOWNSCALES, FRAME_FILES, IMAGE_FOLDERS, IMAGE_SUFFIXES, copyable_source,
                                         frame_file_name, image_suffix, write_frame_images)
from nerfvo_method.manhattan import ManhattanFrame, Orientation, PlaneEvidence
from nerfvo_method.frontend.keyframe_files import iter_keyframes, read_pose_table
from tracker.trajectory_io import read_lost_timestamps, read_tum

LOGGER = logging.getLogger("nerfvo")
DEPTH_SCALE = 1000.0
"""uint16 depth value per unit of the tracker's scale (nerfstudio's default depth_unit_scale_factor is 1e-3)."""
WRITES_IN_FLIGHT = 8
"""Frames read and not yet written, at most, while the dataset is written."""
DEPTH_FOLDERS = ("depth", *(f"depths_{f}" for f in DOWNSCALES))
"""The depth folders at the same factors (depths_F/: nerfstudio's name for the downscaled depth)."""


@dataclass(frozen=True)
class DatasetFrame:
    """One frame of the dataset: its stream position, time, camera-to-world (OpenCV axes), image, optional prior."""

    position: int
    timestamp: float
    world_from_cam: np.ndarray  # (4, 4)
    image: Optional[np.ndarray]  # (H, W, 3) uint8 RGB; None: its image files are written already (FrameImageWriter)
    depth: Optional[np.ndarray] = None  # (H, W) z-depth, the tracker's unit
    source: Optional[Path] = None  # a JPEG file holding `image`'s pixels as stored, copied as the full-size image


def parse_frames(frames: str) -> Optional[int]:
    """'keyframes' -> None; 'all' -> 1; 'every-N' -> N (every N-th tracked frame)."""
    if frames == "keyframes":
        return None
    if frames == "all":
        return 1
    if frames.startswith("every-") and frames[6:].isdigit() and int(frames[6:]) >= 1:
        return int(frames[6:])
    raise SystemExit(f"--frames {frames}: expected 'keyframes', 'all' or 'every-N' (N a whole number, 1 or more)")


@dataclass
class ExportDatasetArgs:
    """Writes a run's frames, poses, dense priors and patches as a nerfstudio dataset (transforms.json)."""

    load_config: Path
    """The run's config.yml (the files beside it are read; the run need not be where it was made)."""
    output_dir: Path
    """Folder for the dataset (created)."""
    poses: Literal["refined", "tracking"] = "refined"
    """'refined': the poses after the joint pose optimisation (the last checkpoint's); 'tracking': the tracker's."""
    frames: str = "keyframes"
    """'keyframes' (with their depth priors), 'all' tracked frames, or 'every-N' (every N-th tracked frame)."""
    orientation: Orientation = "planes"
    """'planes': the world turned so that the floor is level and the walls face the axes; 'tracker': kept as tracked."""


def patch_points(keyframe) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) world points of a keyframe's patches with a finite positive depth, and their (P, 3) uint8 RGB colours."""
    world, uv = keyframe.patch_points()
    h, w = keyframe.image.shape[:2]
    px = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
    return world, keyframe.image[px[:, 1], px[:, 0]]


@dataclass
class KeyframeDigest:
    """What a dataset needs of a run's keyframes beside their frames, gathered in one pass over them (`of`), so that
    they are read one at a time and never all held: the intrinsics, the evidence of the scene's planes, the patches'
    coloured cloud, and whether every keyframe has a dense prior."""

    intrinsics: np.ndarray
    """(4,) fx fy cx cy of the keyframes' images."""
    planes: PlaneEvidence
    points: list[np.ndarray]
    """Each keyframe's (P, 3) patch points in the world."""
    colours: list[np.ndarray]
    """Their (P, 3) uint8 RGB colours."""
    with_depth: bool
    """Every keyframe has a dense prior (the dataset then has depth_file_path per frame)."""
    count: int

    @classmethod
    def of(cls, keyframes: Iterable) -> Optional["KeyframeDigest"]:
        """The digest of `keyframes` (consumed once); None where there are none."""
        digest = None
        for keyframe in keyframes:
            if digest is None:
                digest = cls(np.asarray(keyframe.intrinsics, np.float64), PlaneEvidence(), [], [], True, 0)
            digest.planes.add(keyframe)
            points, colours = patch_points(keyframe)
            digest.points.append(points)
            digest.colours.append(colours)
            digest.with_depth &= keyframe.prior is not None
            digest.count += 1
        return digest

    def cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) the patches' world points and (N, 3) their colours."""
        return np.concatenate(self.points), np.concatenate(self.colours)


def run_digest(run_dir: Path) -> KeyframeDigest:
    """The digest of the run's keyframes; SystemExit naming the folder where it has none."""
    try:
        digest = KeyframeDigest.of(iter_keyframes(run_dir))
    except (OSError, ValueError) as err:
        raise SystemExit(f"nerfvo-export-dataset: {run_dir}: no keyframes to export ({err})") from None
    if digest is None:
        raise SystemExit(f"nerfvo-export-dataset: {run_dir / 'keyframes.txt'}: no keyframes")
    return digest


def keyframe_frames(run_dir: Path, keyframes: Iterable, poses: str, with_depth: bool) -> Iterator[DatasetFrame]:
    """The keyframes at their tracked or refined poses, with their dense priors where `with_depth` (every keyframe
    has one), one at a time."""
    refined_path = Path(run_dir) / "keyframes_refined.txt"
    refined = {}
    if poses == "refined" and refined_path.is_file():
        frames, _, refined_poses = read_pose_table(refined_path)
        refined = {int(k): pose for k, pose in zip(frames, refined_poses)}
    for k in keyframes:
        yield DatasetFrame(k.frame_index, k.timestamp, refined.get(k.frame_index, k.world_from_cam), k.image,
                           k.prior.depth if with_depth else None)


def tracked_frames(run_dir: Path, stream, poses: str, every: int, images_written: Mapping[int, tuple[int, int]] = {}
                   ) -> Iterator[DatasetFrame]:
    """Every `every`-th frame of `stream` with a tracked pose (lost frames left out), read one at a time (not those in
    `images_written`, whose image files are there already: no image); the poses from trajectory_refined.txt ('refined',
    where it exists) or trajectory_tracking.txt."""
    run_dir = Path(run_dir)
    path = run_dir / "trajectory_refined.txt"
    if poses != "refined" or not path.is_file():
        path = run_dir / "trajectory_tracking.txt"
    if not path.is_file():
        raise SystemExit(f"nerfvo-export-dataset: {path}: missing (the run never tracked a frame)")
    timestamps, world_from_cam = read_tum(path)
    lost = read_lost_timestamps(run_dir / "trajectory_tracking.txt")
    for position in range(0, min(len(timestamps), len(stream)), every):
        if np.any(np.abs(lost - timestamps[position]) < 1e-6):
            continue
        image = None if position in images_written else stream.image(position)
        yield DatasetFrame(position, float(timestamps[position]), world_from_cam[position], image,
                           source=None if image is None else copyable_source(stream, position))


def _write_frame(out: Path, frame: DatasetFrame, suffix: str, size: Optional[tuple[int, int]] = None) -> dict:
    """Writes one frame's images as `suffix` (unless it has none: they are written, `size` its (width, height)) and
    depth into the dataset `out`; returns its transforms.json entry, with the image's (width, height) as "size"."""
    name = frame_file_name(frame.position)
    if frame.image is not None:
        size = write_frame_images(out, frame.position, frame.image, suffix, frame.source)
    entry = {"file_path": f"{IMAGE_FOLDERS[0]}/{frame_file_name(frame.position, suffix)}",
             "transform_matrix": opencv_to_nerfstudio(frame.world_from_cam).tolist(),
             "timestamp": frame.timestamp, "size": size}
    if frame.depth is not None:
        depth = np.nan_to_num(frame.depth, nan=0.0, posinf=0.0, neginf=0.0)
        depth = np.clip(depth * DEPTH_SCALE + 0.5, 0, 65535).astype(np.uint16)
        for factor, folder in zip((1, *DOWNSCALES), DEPTH_FOLDERS):
            (out / folder).mkdir(exist_ok=True)
            small = depth[::factor, ::factor][: size[1] // factor, : size[0] // factor]
            cv2.imwrite(str(out / folder / name), small)
        entry["depth_file_path"] = f"{DEPTH_FOLDERS[0]}/{name}"
    return entry


def write_dataset(out: Path, intrinsics: Sequence[float], frames: Iterable[DatasetFrame],
                  cloud: Optional[Sequence[np.ndarray]] = None, turn: Optional[ManhattanFrame] = None,
                  images_written: Mapping[int, tuple[int, int]] = {}, suffix: str = ".png") -> Path:
    """Writes `frames` (images as `suffix`, depth where each has it, poses), PINHOLE intrinsics (fx, fy, cx, cy, OpenCV
    pixel centres) and the keyframes' patch `cloud` ((N, 3) points, (N, 3) uint8 colours; None or empty: no point
    cloud) as a nerfstudio dataset in `out`, its world turned
    by `turn` (None: the frames' world); `images_written`: the (width, height) of the frames without an image, whose
    image files are in `out` already. Returns the path of transforms.json."""
    out = Path(out)
    dataset_from_world = np.eye(4)
    if turn is not None:
        dataset_from_world[:3, :3] = turn.rotation
        frames = (replace(f, world_from_cam=dataset_from_world @ f.world_from_cam) for f in frames)
    fx, fy, cx, cy = (float(v) for v in intrinsics[:4])
    for folder in IMAGE_FOLDERS:
        (out / folder).mkdir(parents=True, exist_ok=True)
    written: list[dict] = []
    # The frames are read here, in order, and written by two threads (OpenCV's encoders release the interpreter),
    # at most WRITES_IN_FLIGHT at a time so that a long sequence is never held in memory.
    with ThreadPoolExecutor(2, thread_name_prefix="nerfvo-export") as pool:
        pending: deque = deque()
        for frame in frames:
            pending.append(pool.submit(_write_frame, out, frame, suffix, images_written.get(frame.position)))
            if len(pending) >= WRITES_IN_FLIGHT:
                written.append(pending.popleft().result())
        written.extend(job.result() for job in pending)
    if not written:
        raise SystemExit(f"nerfvo-export-dataset: no frames to write to {out} (every frame lost?)")
    with_cloud = cloud is not None and len(cloud) > 0
    if with_cloud:
        points, colours = cloud
        write_point_cloud(out / "sparse_pc.ply", np.asarray(points) @ dataset_from_world[:3, :3].T, colours)
    size = written[-1]["size"]
    for entry in written:
        del entry["size"]
    transforms = {
        "camera_model": "PINHOLE", "w": int(size[0]), "h": int(size[1]), "fl_x": fx, "fl_y": fy,
        # nerfstudio's pixel centres are at half-integers, OpenCV's at integers.
        "cx": cx + 0.5, "cy": cy + 0.5,
        # The tracker's scale is kept and its world turned by applied_transform (dataset world from the trajectory
        # files'): transform_matrix is applied_transform @ the trajectory's pose, in nerfstudio's camera axes.
        "applied_transform": dataset_from_world[:3].tolist(), "applied_scale": 1.0,
        "frames": written,
    }
    if turn is not None:  # nerfstudio's own orientation (the cameras' mean up to +z) would tilt the level floor
        transforms["orientation_override"] = "none"
        transforms["orientation"] = turn.describe()
    if with_cloud:
        transforms["ply_file_path"] = "sparse_pc.ply"
    path = out / "transforms.json"
    path.write_text(json.dumps(transforms, indent=2) + "\n")
    _remove_stale_frames(out, written, with_cloud=with_cloud)
    return path


def write_point_cloud(path: Path, points: np.ndarray, colours: np.ndarray) -> None:
    """Writes (N, 3) points and their (N, 3) uint8 RGB colours as a binary PLY with the vertex properties nerfstudio's
    own `sparse_pc.ply` has (float x y z, uint8 red green blue), which Open3D reads for splatfacto. Written here,
    as nerfstudio writes its own, rather than through Open3D, whose import alone takes 0.6-0.8 s."""
    vertex = np.empty(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                          ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for i, axis in enumerate("xyz"):
        vertex[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        vertex[channel] = colours[:, i]
    header = "".join(["ply\n", "format binary_little_endian 1.0\n", f"element vertex {len(vertex)}\n",
                      *(f"property float {axis}\n" for axis in "xyz"),
                      *(f"property uchar {channel}\n" for channel in ("red", "green", "blue")), "end_header\n"])
    with open(path, "wb") as file:
        file.write(header.encode("ascii"))
        file.write(vertex.tobytes())


def _remove_stale_frames(out: Path, written: list[dict], with_cloud: bool) -> None:
    """Removes what an earlier export into `out` left that transforms.json no longer lists: frame images and depths
    of this module's naming (`FRAME_FILES`, of either image suffix) in its folders, and a point cloud where none was
    written."""
    images = {Path(e["file_path"]).name for e in written}
    depths = {Path(e["depth_file_path"]).name for e in written if "depth_file_path" in e}
    folders = [*((f, images) for f in IMAGE_FOLDERS), *((f, depths) for f in DEPTH_FOLDERS)]
    stale = [p for folder, keep in folders if (out / folder).is_dir()
             for p in (out / folder).glob(FRAME_FILES) if p.suffix in IMAGE_SUFFIXES and p.name not in keep]
    if not with_cloud and (out / "sparse_pc.ply").is_file():
        stale.append(out / "sparse_pc.ply")
    for p in stale:
        p.unlink()
    if stale:
        LOGGER.info("removed %d files of an earlier export from %s", len(stale), out)


def export_dataset(run_dir: Path, out: Path, poses: str = "refined", frames: str = "keyframes",
                   stream=None, orientation: Orientation = "planes", digest: Optional[KeyframeDigest] = None,
                   images_written: Mapping[int, tuple[int, int]] = {}) -> Path:
    """Writes the dataset of the run in `run_dir` to `out`: its keyframes, or its tracked frames read from `stream`
    (the run's frame stream, opened from its config.yml where not given), in the world `orientation` names.
    `digest`: the run's keyframes' digest where the caller has made it already; `images_written`: the (width, height)
    of the tracked frames whose image files are in `out` already (`FrameImageWriter`). The images are JPEG where the
    stream's frames are JPEG files (`image_suffix`; PNG for keyframes exported without the stream). The keyframes
    are read one at a time (twice for 'keyframes': the digest, then the frames). Returns transforms.json's path."""
    run_dir = Path(run_dir)
    every = parse_frames(frames)
    digest = digest if digest is not None else run_digest(run_dir)
    if every is None:
        chosen: Iterable[DatasetFrame] = keyframe_frames(run_dir, iter_keyframes(run_dir), poses, digest.with_depth)
        if stream is not None:  # (a keyframe's image is its stream frame)
            chosen = (replace(f, source=copyable_source(stream, f.position)) for f in chosen)
    else:
        stream = stream if stream is not None else _stream_of(run_dir)
        chosen = tracked_frames(run_dir, stream, poses, every, images_written)
    turn = digest.planes.frame() if orientation == "planes" else None
    suffix = image_suffix(stream) if stream is not None else ".png"
    return write_dataset(out, digest.intrinsics, chosen, digest.cloud(), turn, images_written, suffix)


def _stream_of(run_dir: Path):
    import yaml

    from dataparsers.stream import DataError

    config = yaml.load((run_dir / "config.yml").read_text(), Loader=yaml.Loader)
    try:
        return config.pipeline.datamanager.dataparser.open()
    except DataError as err:
        raise SystemExit(f"nerfvo-export-dataset: the run's frames cannot be read: {err}") from None


def entrypoint() -> None:
    args = tyro.cli(ExportDatasetArgs)
    if not args.load_config.is_file():
        raise SystemExit(f"nerfvo-export-dataset: {args.load_config}: no such config.yml")
    try:
        path = export_dataset(args.load_config.parent, args.output_dir, args.poses, args.frames,
                              orientation=args.orientation)
    except OSError as err:
        raise SystemExit(f"nerfvo-export-dataset: {err}") from None
    transforms = json.loads(path.read_text())
    orientation = f" (world: {transforms['orientation']})" if "orientation" in transforms else ""
    print(f"wrote {len(transforms['frames'])} frames to {path}{orientation}; "
          f"next: ns-train nerfacto --data {args.output_dir}")


if __name__ == "__main__":
    entrypoint()

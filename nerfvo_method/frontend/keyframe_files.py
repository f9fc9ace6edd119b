"""The keyframes in the run directory, written as they arrive and read back to replay a finished run.

    RUN/keyframes/NNNNNN.png   the keyframe's image (NNNNNN: its position in the input stream)
    RUN/keyframes/NNNNNN.npz   intrinsics, timestamp, the tracker's patches, the dense prior (camera frame)
    RUN/keyframes.txt          the tracker's current keyframe poses in the TUM format (evo reads it), one line per
                               store slot in slot order, rewritten whenever a pose changes
    RUN/keyframes_index.txt    `slot stream_position` of each of those lines
    RUN/keyframes_refined.txt  the refined keyframe poses (TUM, the same slots), written with each checkpoint
"""

from __future__ import annotations

import os
import threading
import zipfile
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Iterator, Optional

import cv2
import numpy as np

from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe
from tracker.trajectory_io import poses_from_fields, write_lines_atomically, write_tum

INDEX = "keyframes_index.txt"
"""The slot and stream position of each line of keyframes.txt and keyframes_refined.txt (beside them)."""
INDEX_HEADER = "# slot stream_position"
NPZ_LEVEL = 1
"""zlib level of the keyframes' .npz files: level 1 writes them in half the time of numpy's default (6) for files
4 % larger (a 320x240 keyframe with its prior: 18 against 37 ms, 420 against 403 kB)."""


def save_npz(path: Path, arrays: dict, level: int = NPZ_LEVEL) -> None:
    """`np.savez_compressed` at zlib level `level` (numpy's own format; `np.load` reads it)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as archive:
        for name, value in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as file:
                np.lib.format.write_array(file, np.asanyarray(value), allow_pickle=False)


def write_pose_table(path: Path, frame_index: np.ndarray, timestamps: np.ndarray, world_from_cam: np.ndarray) -> None:
    """Keyframe poses in slot order as a TUM file, with their slots and stream positions in `INDEX` beside it (the
    index first, so that it always covers the poses' lines)."""
    path = Path(path)
    write_lines_atomically(path.with_name(INDEX), [INDEX_HEADER] + [f"{slot} {k}" for slot, k in enumerate(frame_index)])
    write_tum(path, np.asarray(timestamps), world_from_cam)


def read_pose_table(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K,) stream positions, (K,) timestamps, (K, 4, 4) poses of a table written by `write_pose_table`."""
    path = Path(path)
    rows = np.loadtxt(path, comments="#", ndmin=2)
    if rows.shape[1] != 8:
        raise ValueError(f"{path}: not a TUM keyframe table (timestamp tx ty tz qx qy qz qw)")
    index_path = path.with_name(INDEX)
    if not index_path.is_file():
        raise ValueError(f"{index_path}: missing (the slots and stream positions of {path.name})")
    index = np.loadtxt(index_path, comments="#", ndmin=2)
    if index.shape[1] != 2 or len(index) < len(rows) or not np.array_equal(index[:, 0], np.arange(len(index))):
        raise ValueError(f"{index_path}: not an index of {path.name} ({INDEX_HEADER[2:]} per line)")
    return index[: len(rows), 1].astype(np.int64), rows[:, 0], poses_from_fields(rows[:, 1:8])


class KeyframeWriter:
    """Writes each keyframe once (its .npz again where its prior changes), and the pose table whenever asked (called
    from the dense-geometry thread). With `background`, the files are written on a thread of their own, in the order
    asked (a keyframe's files before any later pose table, so that the table never lists a keyframe without them),
    at most `in_flight` jobs behind; a failed write is raised by the next call or by `flush`."""

    def __init__(self, run_dir: Path, background: bool = False, in_flight: int = 4):
        self.run_dir = Path(run_dir)
        self.folder = self.run_dir / "keyframes"
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="nerfvo-keyframe-files") if background else None
        self._room = threading.BoundedSemaphore(max(1, in_flight))
        self._jobs: deque[Future] = deque()
        self._last: dict[int, Future] = {}
        """The last job that writes each keyframe's files."""

    def write(self, keyframe: Keyframe, image: bool = True) -> None:
        """Writes the keyframe's files; `image=False`: its .npz alone (its prior changed; the image is written)."""
        self._run(keyframe.frame_index, self._write, keyframe, image)

    def rescale_depth(self, frame_index: int, factor: float, patch_depth: np.ndarray) -> None:
        """Multiplies the prior depth in a keyframe's .npz by `factor` and records its new patch depths (the tracker
        moved them), where no store holds the prior."""
        self._run(frame_index, self._rescale_depth, frame_index, factor, np.array(patch_depth))

    def write_poses(self, frame_index: np.ndarray, timestamps: np.ndarray, world_from_cam: np.ndarray,
                    name: str = "keyframes.txt") -> None:
        self._run(None, self._write_poses, np.array(frame_index), np.array(timestamps), np.array(world_from_cam), name)

    def read_image(self, frame_index: int) -> np.ndarray:
        """A keyframe's image read back from its file, once the writes asked for so far have made it."""
        with self._lock:
            job = self._last.get(int(frame_index))
        if job is not None:
            job.result()
        return read_keyframe_image(self.run_dir, int(frame_index))

    def flush(self) -> None:
        """Waits for every write asked for; raises the first that failed."""
        while True:
            with self._lock:
                if not self._jobs:
                    return
                job = self._jobs.popleft()
            job.result()

    def _run(self, frame_index: Optional[int], work, *args) -> None:
        if self._pool is None:
            work(*args)
            return
        self._raise_failed()
        self._room.acquire()
        try:
            job = self._pool.submit(work, *args)
        except BaseException:
            self._room.release()
            raise
        job.add_done_callback(lambda _: self._room.release())
        with self._lock:
            self._jobs.append(job)
            if frame_index is not None:
                self._last[int(frame_index)] = job

    def _raise_failed(self) -> None:
        with self._lock:
            while self._jobs and self._jobs[0].done():
                job = self._jobs.popleft()
                if job.exception() is not None:
                    raise job.exception()

    def _write(self, keyframe: Keyframe, image: bool) -> None:
        stem = self.folder / f"{keyframe.frame_index:06d}"
        if image:
            bgr = cv2.cvtColor(keyframe.image, cv2.COLOR_RGB2BGR)
            if not cv2.imwrite(str(stem.with_suffix(".png")), bgr):
                raise OSError(f"{stem.with_suffix('.png')}: could not write the keyframe's image")
        arrays = dict(frame_index=keyframe.frame_index, timestamp=keyframe.timestamp, intrinsics=keyframe.intrinsics,
                      world_from_cam=keyframe.world_from_cam, patch_uv=keyframe.patch_uv,
                      patch_depth=keyframe.patch_depth)
        prior = keyframe.prior
        if prior is not None:
            arrays.update(depth=prior.depth.astype(np.float16), depth_confidence=prior.depth_confidence,
                          normal=prior.normal.astype(np.float16), normal_confidence=prior.normal_confidence)
        save_npz(stem.with_suffix(".npz"), arrays)

    def _rescale_depth(self, frame_index: int, factor: float, patch_depth: np.ndarray) -> None:
        path = self.folder / f"{frame_index:06d}.npz"
        try:
            with np.load(path) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError) as err:
            raise OSError(f"{path}: the keyframe's file cannot be read back to rescale its depth ({err})") from None
        if "depth" in arrays:
            arrays["depth"] = (arrays["depth"].astype(np.float32) * np.float32(factor)).astype(np.float16)
        arrays["patch_depth"] = patch_depth
        save_npz(path, arrays)

    def _write_poses(self, frame_index: np.ndarray, timestamps: np.ndarray, world_from_cam: np.ndarray,
                     name: str) -> None:
        write_pose_table(self.run_dir / name, frame_index, timestamps, world_from_cam)


def has_keyframes(run_dir: Path) -> bool:
    return (Path(run_dir) / "keyframes.txt").is_file()


def read_keyframes(run_dir: Path) -> list[Keyframe]:
    """The keyframes of a run, in slot order, at the poses of its keyframe table (`iter_keyframes`, all held)."""
    return list(iter_keyframes(run_dir))


def iter_keyframes(run_dir: Path, ahead: int = 4) -> Iterator[Keyframe]:
    """The keyframes of a run one at a time, in slot order, at the poses of its keyframe table; at most `ahead` are
    read in advance, on as many threads (OpenCV's decoding and zlib's inflation release the interpreter lock: 26
    keyframes of 1920x1440 took 5.3 s one after another), so that a long run's keyframes are never all held."""
    run_dir = Path(run_dir)
    frames, _, poses = read_pose_table(run_dir / "keyframes.txt")
    with ThreadPoolExecutor(max_workers=max(1, min(ahead, os.cpu_count() or 1))) as pool:
        pending: deque = deque()
        for k, pose in zip(frames, poses):
            pending.append(pool.submit(read_keyframe, run_dir, int(k), pose))
            if len(pending) >= ahead:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def read_keyframe_image(run_dir: Path, k: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB: the image of the keyframe of stream position `k` in `run_dir`/keyframes."""
    path = Path(run_dir) / "keyframes" / f"{k:06d}.png"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: missing or unreadable keyframe image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_keyframe(run_dir: Path, k: int, world_from_cam: np.ndarray) -> Keyframe:
    """The keyframe of stream position `k` from its files in `run_dir`/keyframes, at the pose `world_from_cam`."""
    stem = Path(run_dir) / "keyframes" / f"{k:06d}"
    image = read_keyframe_image(run_dir, k)
    try:
        data = np.load(stem.with_suffix(".npz"))
    except (OSError, ValueError) as err:
        raise ValueError(f"{stem.with_suffix('.npz')}: {err}") from None
    prior = None
    if "depth" in data:
        prior = DensePrior(data["depth"].astype(np.float32), data["depth_confidence"],
                           data["normal"].astype(np.float32), data["normal_confidence"])
    return Keyframe(k, float(data["timestamp"]), image, data["intrinsics"],
                    world_from_cam, data["patch_uv"], data["patch_depth"], prior)

"""What a synthetic sequence varies beyond its room: the camera's motion, the walls' texture family and the sensor
(exposure drift, noise, motion blur), so that the tracker is chosen and judged on more than one kind of footage."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, Optional

import cv2
import numpy as np

from dataparsers.synthetic.scene import TEXTURE_SIZE, RoomScene

Motion = Literal["handheld", "rotation", "forward"]
Texture = Literal["procedural", "smooth", "photos"]


@dataclass(frozen=True)
class Variation:
    """How a generated sequence departs from the default room and camera."""

    motion: Motion = "handheld"
    """'handheld': an arc through the room with a hand's shake; 'rotation': the same gaze from a point that moves
    under 2 mm a frame (a camera turned on the spot); 'forward': a car's camera along a street with a left turn."""
    speed: float = 1.0
    """Multiplies the camera's motion a frame (1: about 0.5 degrees and 7 mm a frame; forward: 0.3 m a frame)."""
    fov: Optional[float] = None
    """Horizontal field of view, degrees (default: 58 in the room, 85 on the street)."""
    texture: Texture = "procedural"
    """'procedural': the room's own materials; 'smooth': the same at a third of the contrast, blurred (low-contrast
    walls); 'photos': the images of --photos tiled on every surface, about 1 m a tile (repetitive, like shelves)."""
    photos: Optional[Path] = None
    """Folder of images (JPEG or PNG) that --texture photos tiles."""
    exposure: float = 0.0
    """Relative amplitude of a slow drift of gain and offset over the sequence (0.3: +-30 %), as auto-exposure gives."""
    noise: float = 0.0
    """Standard deviation of the sensor's Gaussian noise (grey levels of 255)."""
    blur: int = 1
    """Motion blur: each frame averages this many renders along the motion since the previous frame (1: none)."""

    def check(self) -> None:
        if self.speed <= 0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        if self.fov is not None and not 10 <= self.fov <= 150:
            raise ValueError(f"fov must be between 10 and 150 degrees, got {self.fov}")
        if self.blur < 1:
            raise ValueError(f"blur must be at least 1, got {self.blur}")
        if self.texture == "photos" and (self.photos is None or not Path(self.photos).is_dir()):
            raise ValueError(f"--texture photos needs --photos FOLDER of images, got {self.photos}")


def apply_texture(scene: RoomScene, variation: Variation, seed: int) -> RoomScene:
    """The scene with the variation's texture family."""
    if variation.texture == "procedural":
        return scene
    if variation.texture == "smooth":
        mean = scene.textures.mean(axis=(1, 2), keepdims=True)
        smooth = np.stack([cv2.GaussianBlur(t, (0, 0), 3.0) for t in scene.textures])
        return replace(scene, textures=(mean + (smooth - mean) / 3.0).astype(np.float32))
    files = sorted(p for p in Path(variation.photos).iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        raise ValueError(f"{variation.photos}: no JPEG or PNG images to tile")
    rng = np.random.default_rng(seed + 3000)
    tiles = TEXTURE_SIZE // 6  # one texture covers 6 m: a tile is 1 m
    textures = []
    for _ in range(len(scene.textures)):
        image = cv2.imread(str(files[int(rng.integers(len(files)))]), cv2.IMREAD_COLOR)
        tile = cv2.resize(image, (tiles, tiles), interpolation=cv2.INTER_AREA)[..., ::-1].astype(np.float32) / 255
        reps = -(-TEXTURE_SIZE // tiles)
        textures.append(np.tile(tile, (reps, reps, 1))[:TEXTURE_SIZE, :TEXTURE_SIZE])
    return replace(scene, textures=np.stack(textures))


def sensor(rgb: np.ndarray, index: int, num_frames: int, variation: Variation, seed: int) -> np.ndarray:
    """(H, W, 3) uint8 frame `index` after the variation's exposure drift and noise."""
    if variation.exposure == 0 and variation.noise == 0:
        return rgb
    image = rgb.astype(np.float32)
    if variation.exposure:
        phase = np.random.default_rng(seed + 4000).uniform(0, 2 * np.pi, 2)
        t = 2 * np.pi * index / max(num_frames, 1)
        gain = 1 + variation.exposure * np.sin(1.5 * t + phase[0])
        offset = 40 * variation.exposure * np.sin(2.3 * t + phase[1])
        image = image * gain + offset
    if variation.noise:
        image += np.random.default_rng([seed, index]).normal(0, variation.noise, image.shape)
    return np.clip(image + 0.5, 0, 255).astype(np.uint8)

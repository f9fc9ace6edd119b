"""A nerfstudio dataset whose images come from a `FrameStream` (undistorted, resized, clear errors)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from nerfstudio.data.datasets.base_dataset import InputDataset


class FrameStreamDataset(InputDataset):
    """Reads image i through the frame stream the dataparser put in its metadata, not through PIL. (Training rays
    come from the keyframe store; this dataset serves nerfstudio's viewer and exporters.)"""

    def get_numpy_image(self, image_idx: int) -> npt.NDArray[np.uint8]:
        stream = self._dataparser_outputs.metadata["frame_stream"]
        position = self._dataparser_outputs.metadata["stream_indices"][image_idx]
        image = stream.image(position)
        if self.scale_factor != 1.0:
            import cv2

            h, w = image.shape[:2]
            image = cv2.resize(image, (int(w * self.scale_factor), int(h * self.scale_factor)), cv2.INTER_AREA)
        return image

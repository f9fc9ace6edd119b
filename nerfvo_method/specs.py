"""nerfstudio dataparser registrations (entry points in pyproject.toml), one per layout. `ns-train nerfvo` takes one
of these names as its optional positional argument (`LayoutName` in trainer.py), or the layout as
--pipeline.datamanager.dataparser.format."""

from __future__ import annotations

from nerfstudio.plugins.registry_dataparser import DataParserSpecification

from nerfvo_method.dataparser import NerfVODataParserConfig


def _spec(format: str, description: str) -> DataParserSpecification:
    return DataParserSpecification(config=NerfVODataParserConfig(format=format), description=description)


nerfvo_data = _spec("auto", "any sequence nerfvo reads; the layout is detected from the folder")
nerfvo_replica = _spec("replica", "Replica (NICE-SLAM layout) and nerfvo-synth sequences")
nerfvo_tum = _spec("tum", "TUM RGB-D (rgb.txt, depth.txt, groundtruth.txt)")
nerfvo_scannet = _spec("scannet", "ScanNet as exported (color/, depth/, pose/, intrinsic/)")
nerfvo_kitti = _spec("kitti", "KITTI odometry (image_0/, calib.txt, poses)")
nerfvo_7scenes = _spec("7scenes", "Microsoft 7-Scenes (seq-XX/ or one sequence's flat folder)")
nerfvo_images = _spec("images", "an image folder or a video, with calib.txt: fx fy cx cy [k1 k2 p1 p2 [k3]]")

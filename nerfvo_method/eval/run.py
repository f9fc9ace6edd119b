"""Evaluates a finished `ns-train nerfvo` run: trajectory, novel views, geometry and runtime (paper, section V-C)."""

from __future__ import annotations

import json
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import trimesh

from nerfvo_method.eval import mesh_metrics, pictures
from tracker.trajectory_error import ATE, ate
from tracker.trajectory_plot import trajectory_top_view
from nerfvo_method.eval.image_metrics import ImageMetrics
from nerfvo_method.run_location import as_run_in


@dataclass
class EvalOptions:
    num_frames: int = 125
    """Evaluation frames, spaced evenly along the sequence (the paper's 125)."""
    threshold: float = 0.05
    """Distance threshold of precision / recall / F1, in the ground truth's units (metres)."""
    voxel_size: Optional[float] = None
    """TSDF voxel size in metres (default: 1/200 of the reference's extent, at least 1 cm)."""
    pictures: bool = True
    picture_frames: int = 4


class PhaseTimer:
    """Wall seconds of the evaluation's phases, by name (reported in metrics.json)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def evenly_spaced(count: int, wanted: int) -> np.ndarray:
    return np.unique(np.linspace(0, count - 1, min(wanted, count)).round().astype(np.int64))


def _z_from_distance(distance: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Ray distance (unit ray directions, as nerfstudio renders) -> z-depth, for intrinsics fx fy cx cy."""
    from nerfvo_method.dense.normals import backproject

    return distance / np.linalg.norm(backproject(np.ones_like(distance), intrinsics), axis=-1)


def trajectory_scores(gt: np.ndarray, tracked: np.ndarray, refined: np.ndarray, keyframes: np.ndarray,
                      refined_keyframes: np.ndarray) -> dict[str, ATE]:
    """The ATE of the tracking and the refined trajectory, over every frame and over the keyframes: gt, tracked,
    refined (N, 4, 4) camera-to-world of the same N frames, keyframes (K,) their rows, refined_keyframes (K, 4, 4)."""
    return {
        "tracking_all": ate(tracked, gt), "tracking_keyframes": ate(tracked[keyframes], gt[keyframes]),
        "refined_all": ate(refined, gt), "refined_keyframes": ate(refined_keyframes, gt[keyframes]),
    }


def check_checkpoint(run_dir: Path) -> None:
    """SystemExit naming the file where the run's latest checkpoint is missing or corrupt (torch checkpoints are zip
    archives: every member's CRC is checked)."""
    import zipfile

    checkpoints = sorted((run_dir / "nerfstudio_models").glob("step-*.ckpt"))
    if not checkpoints:
        raise SystemExit(f"nerfvo-eval: {run_dir / 'nerfstudio_models'}: no checkpoint (step-*.ckpt)")
    latest = checkpoints[-1]
    try:
        with zipfile.ZipFile(latest) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError) as err:
        raise SystemExit(f"nerfvo-eval: {latest}: not a readable checkpoint ({err})") from None
    if bad is not None:
        raise SystemExit(f"nerfvo-eval: {latest}: corrupt checkpoint ({bad} fails its CRC)")


def evaluate(config_path: Path, output_dir: Path, gt_mesh: Optional[Path] = None,
             options: Optional[EvalOptions] = None, console=None) -> dict:
    from nerfstudio.utils.eval_utils import eval_setup

    from nerfvo_method.dataparser import make_cameras
    from nerfvo_method.conventions import opencv_to_nerfstudio

    options = options or EvalOptions()
    say = console.print if console is not None else print
    output_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    timed = PhaseTimer()
    run_dir = Path(config_path).resolve().parent
    check_checkpoint(run_dir)
    with timed("load"):
        config, pipeline, _, step = eval_setup(config_path, test_mode="test",
                                               update_config_callback=lambda c: as_run_in(c, run_dir))
    pipeline.eval()
    datamanager = pipeline.datamanager
    stream = datamanager.train_dataparser_outputs.metadata["frame_stream"]
    keyframes = datamanager.keyframe_positions()
    transform = datamanager.scene_transform
    if not stream.has_gt_poses:
        raise SystemExit(f"nerfvo-eval: {stream.root} has no ground-truth poses to evaluate against")
    gt = stream.gt_poses()
    _, tracked = datamanager.tracked_every_frame()
    if len(tracked) != len(stream):
        raise SystemExit(f"nerfvo-eval: {run_dir / 'trajectory_tracking.txt'} has {len(tracked)} poses for "
                         f"{len(stream)} frames (an interrupted run?)")
    refined_keyframes = pipeline.refined_world_from_cam()
    _, refined = pipeline.refined_every_frame(refined_keyframes)

    # ---- trajectory -----------------------------------------------------------------------------------------
    scores = trajectory_scores(gt, tracked, refined, keyframes, refined_keyframes)
    metrics: dict = {"run": str(run_dir), "step": int(step), "frames": len(stream), "keyframes": len(keyframes),
                     "ate": {k: v.as_dict() for k, v in scores.items()}}
    say(f"nerfvo-eval: ATE RMSE tracking {scores['tracking_all'].rmse:.4f}, refined {scores['refined_all'].rmse:.4f}"
        f" (all frames; keyframes {scores['tracking_keyframes'].rmse:.4f} / {scores['refined_keyframes'].rmse:.4f})")

    # ---- novel views at the ground-truth poses, taken into the NeRF through the refined keyframes' alignment -------
    frames = evenly_spaced(len(stream), options.num_frames)
    frames = frames[np.all(np.isfinite(gt[frames].reshape(len(frames), -1)), 1)]
    to_gt = scores["refined_keyframes"].alignment  # tracker world -> ground-truth world
    estimate_from_gt = to_gt.inverse()
    nerf_poses = opencv_to_nerfstudio(transform.poses_to_nerf(estimate_from_gt.poses(gt[frames])))
    cameras = make_cameras(nerf_poses, stream.intrinsics).to(pipeline.device)
    K = stream.intrinsics.K()
    image_metrics = ImageMetrics()
    per_frame, colors, depths, views, grid, gt_images = [], [], [], [], [], []
    show = set(frames[evenly_spaced(len(frames), options.picture_frames)].tolist())
    render_start = time.perf_counter()
    model_config = pipeline.model.config
    predict_normals = model_config.predict_normals
    for j, i in enumerate(frames):
        # Normals (a gradient per sample) only for the pictures: they cost as much as the rest of a render.
        model_config.predict_normals = predict_normals and int(i) in show
        try:
            with torch.no_grad(), timed("render"):
                outputs = pipeline.model.get_outputs_for_camera(cameras[j : j + 1])
        finally:
            model_config.predict_normals = predict_normals
        rgb = outputs["rgb"].cpu()
        gt_images.append(stream.image(int(i)))
        image = torch.from_numpy(gt_images[-1]).float() / 255.0
        with timed("image_metrics"):
            per_frame.append({"frame": int(i), **image_metrics(rgb, image)})
        distance = outputs["depth"][..., 0].cpu().numpy().astype(np.float64)
        z = _z_from_distance(distance, stream.intrinsics.as_array()) / transform.scale * to_gt.scale  # -> metres
        gt_depth = stream.gt_depth(int(i))
        cam_from_world = np.linalg.inv(gt[i])
        views.append(mesh_metrics.View(K, cam_from_world, stream.intrinsics.width, stream.intrinsics.height, gt_depth))
        colors.append((rgb.clamp(0, 1).numpy() * 255).astype(np.uint8))
        depths.append(z.astype(np.float32))
        if int(i) in show:
            normal = outputs["normals"].cpu().numpy() if "normals" in outputs else None
            grid.append({"rendered": rgb.numpy(), "gt": image.numpy(), "depth": z, "normal": normal,
                         "title": f"frame {int(i)}"})
    render_seconds = time.perf_counter() - render_start
    psnr = np.array([f["psnr"] for f in per_frame])
    metrics["novel_views"] = {
        "frames": len(per_frame), "psnr": float(psnr.mean()), "ssim": float(np.mean([f["ssim"] for f in per_frame])),
        "lpips": float(np.mean([f["lpips"] for f in per_frame])) if image_metrics.lpips_available else None,
        "lpips_available": image_metrics.lpips_available, "render_seconds": render_seconds,
    }
    say(f"nerfvo-eval: {len(per_frame)} views, PSNR {metrics['novel_views']['psnr']:.2f} dB, "
        f"SSIM {metrics['novel_views']['ssim']:.3f} ({render_seconds:.0f} s)")

    # ---- geometry -------------------------------------------------------------------------------------------------
    with timed("reference_mesh"):
        reference, reference_source = _reference_mesh(gt_mesh, stream, gt_images, views, options)
    if reference is not None:
        extent = float(np.linalg.norm(np.ptp(reference.vertices, axis=0))) if len(reference.vertices) else 1.0
        voxel = options.voxel_size or max(extent / 200.0, 0.01)
        max_depth = float(max(np.percentile(np.concatenate([d[d > 0] for d in depths] or [np.ones(1)]), 99), 0.1))
        with timed("tsdf"):
            estimate = mesh_metrics.tsdf_fusion(colors, depths, views, voxel, max_depth * 1.05)
        with timed("cull"):
            estimate = mesh_metrics.cull(estimate, views, max_edge=options.threshold)
            reference = mesh_metrics.cull(reference, views, max_edge=options.threshold)
    if reference is not None and len(estimate.faces) == 0:
        metrics["geometry"] = {"reference": reference_source, "empty": True}
        say("nerfvo-eval: the mesh is empty (no surface in the rendered depth where the cameras look; the run may be "
            "too short): geometry not scored")
    elif reference is not None:
        with timed("mesh_scores"):
            before_icp = mesh_metrics.score(estimate, reference, options.threshold)
        with timed("icp"):
            refine = mesh_metrics.icp(estimate, reference, threshold=2 * options.threshold)
        estimate.apply_transform(refine)
        with timed("mesh_scores"):
            mesh_scores = mesh_metrics.score(estimate, reference, options.threshold)
        estimate.export(output_dir / "mesh_estimate.ply")
        metrics["geometry"] = {
            "reference": reference_source, "voxel_size": voxel, "icp": refine.tolist(),
            "before_icp": {"accuracy_cm": 100 * before_icp.accuracy, "completion_cm": 100 * before_icp.completion,
                           "f1": before_icp.f1},
            "accuracy_cm": 100 * mesh_scores.accuracy, "completion_cm": 100 * mesh_scores.completion,
            "precision": mesh_scores.precision, "recall": mesh_scores.recall, "f1": mesh_scores.f1,
            "threshold_cm": 100 * options.threshold,
        }
        say(f"nerfvo-eval: mesh accuracy {100 * mesh_scores.accuracy:.2f} cm, completion "
            f"{100 * mesh_scores.completion:.2f} cm, F1 {mesh_scores.f1:.3f} at {100 * options.threshold:.0f} cm")
    else:
        metrics["geometry"] = None
        say("nerfvo-eval: no reference geometry (no --gt-mesh, no mesh.ply, no ground-truth depth): geometry skipped")

    # ---- runtime --------------------------------------------------------------------------------------------------
    runtime = {}
    for name in ("runtime_tracking.json", "runtime_mapping.json"):
        if (run_dir / name).is_file():
            runtime.update(json.loads((run_dir / name).read_text()))
    metrics["runtime"] = runtime

    if options.pictures:
        with timed("pictures"):
            up = -np.mean(gt[np.isfinite(gt[:, 0, 0])][:, :3, 1], axis=0)  # OpenCV cameras: -y is up
            valid = np.all(np.isfinite(gt.reshape(len(gt), -1)), 1)
            trajectory_top_view(
                output_dir / "trajectory.png", gt[valid, :3, 3],
                {"tracking": scores["tracking_all"].alignment.points(tracked[valid, :3, 3]),
                 "refined": scores["refined_all"].alignment.points(refined[valid, :3, 3])}, up)
            pictures.view_grid(output_dir / "views.png", grid)
            if reference is not None and len(estimate.faces):
                pictures.mesh_top_view(output_dir / "mesh_top.png", {"nerfvo": estimate, "reference": reference}, up)
    runtime["evaluation_seconds"] = time.perf_counter() - started
    runtime["evaluation_phases_seconds"] = dict(timed.seconds)
    metrics["per_frame"] = per_frame
    (output_dir / "metrics.json").write_text(json.dumps(_finite(metrics), indent=2) + "\n")
    (output_dir / "metrics.md").write_text(markdown_table(metrics))
    say(f"nerfvo-eval: wrote {output_dir / 'metrics.json'} and {output_dir / 'metrics.md'} "
        f"in {runtime['evaluation_seconds']:.0f} s")
    return metrics


def _reference_mesh(gt_mesh, stream, gt_images, views, options):
    if gt_mesh is not None:
        if not Path(gt_mesh).is_file():
            raise SystemExit(f"nerfvo-eval: {gt_mesh}: no such file")
        return trimesh.load(gt_mesh, force="mesh"), str(gt_mesh)
    if (stream.root / "mesh.ply").is_file():
        return trimesh.load(stream.root / "mesh.ply", force="mesh"), str(stream.root / "mesh.ply")
    if all(v.depth is not None for v in views):
        extent = float(np.max([np.percentile(v.depth[v.depth > 0], 99) for v in views if (v.depth > 0).any()]))
        voxel = options.voxel_size or max(extent / 100.0, 0.01)
        mesh = mesh_metrics.tsdf_fusion(gt_images, [v.depth for v in views], views, voxel, extent * 1.05)
        return mesh, "TSDF of the ground-truth depth at the evaluation frames"
    return None, None


def _finite(value):
    """JSON without NaN / Infinity: those become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def markdown_table(metrics: dict) -> str:
    a = metrics["ate"]
    v = metrics["novel_views"]
    g = metrics.get("geometry") or {}
    r = metrics.get("runtime", {})

    def f(x, fmt):
        return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)

    lines = [
        f"# nerfvo-eval: {metrics['run']}",
        "",
        "| ATE RMSE (cm) | tracking | refined |",
        "| --- | --- | --- |",
        f"| all frames | {100 * a['tracking_all']['rmse']:.2f} | {100 * a['refined_all']['rmse']:.2f} |",
        f"| keyframes | {100 * a['tracking_keyframes']['rmse']:.2f} | {100 * a['refined_keyframes']['rmse']:.2f} |",
        "",
        "| views | PSNR | SSIM | LPIPS | Acc. (cm) | Comp. (cm) | Prec. | Recall | F1 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        f"| {v['frames']} | {v['psnr']:.2f} | {v['ssim']:.3f} | {f(v['lpips'], '.3f')} | "
        f"{f(g.get('accuracy_cm'), '.2f')} | {f(g.get('completion_cm'), '.2f')} | {f(g.get('precision'), '.3f')} | "
        f"{f(g.get('recall'), '.3f')} | {f(g.get('f1'), '.3f')} |",
        "",
        "| tracking fps | mapping it/s | keyframes | peak RSS (MiB) | evaluation (s) |",
        "| --- | --- | --- | --- | --- |",
        f"| {f(r.get('tracking_fps'), '.1f')} | {f(r.get('mapping_iterations_per_second'), '.2f')} | "
        f"{metrics['keyframes']} | {f(r.get('peak_rss_mib'), '.0f')} | {r['evaluation_seconds']:.0f} |",
        "",
    ]
    return "\n".join(lines)

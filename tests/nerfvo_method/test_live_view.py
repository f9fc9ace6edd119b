"""The live viewer: a streaming run with nerfstudio's viewer on, opened in headless Chromium; streamed keyframes
appear in viser's scene as they arrive and sit at their refined poses."""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time

import numpy as np
import pytest

CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
    "--disable-default-apps", "--disable-sync", "--disable-extensions", "--no-first-run", "--no-default-browser-check",
    "--metrics-recording-only", "--disable-features=Translate,MediaRouter,OptimizationHints", "--hide-scrollbars",
    "--window-size=1024,768",
]


@pytest.fixture(scope="module")
def sequence40(tmp_path_factory):
    from dataparsers.synthetic.writer import generate_sequence

    return generate_sequence(tmp_path_factory.mktemp("s40v") / "seq", num_frames=40, width=64, height=48, seed=3)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frustums(server) -> dict:
    import viser

    from nerfvo_method.live_view import KEYFRAMES

    return {name: h for name, h in server.scene._handle_from_node_name.items()
            if name.startswith(KEYFRAMES + "/") and isinstance(h, viser.CameraFrustumHandle)}


def test_streamed_keyframes_appear_in_the_viewer(sequence40, tmp_path):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (./scripts/test installs Debian's chromium package)")
    import cv2

    from nerfvo_method.live_view import PATCHES, TRAJECTORY, VISER_SCALE
    from nerfvo_method.method import build_method
    from nerfvo_method.conventions import opencv_to_nerfstudio

    config = build_method().config
    config.profile = "cpu"
    config.output_dir = tmp_path / "outputs"
    config.experiment_name, config.timestamp = "live", "run"
    config.max_num_iterations = 300
    config.steps_per_eval_batch = config.steps_per_eval_image = config.steps_per_save = 100000
    config.vis = "viewer"
    port = _free_port()
    config.viewer.websocket_port, config.viewer.websocket_host = port, "127.0.0.1"
    config.viewer.quit_on_train_completion = True
    datamanager_config = config.pipeline.datamanager
    datamanager_config.dataparser.data = sequence40
    # A 2 Hz camera: the 40 frames stream in for about 20 s, so that the trainer's set-up after the first keyframes
    # (model, viewer) ends well before the last keyframe arrives. At 10 Hz (4 s) a clean-clone CI run had every
    # keyframe in before the first look at the scene, its set-up taking 10 s.
    datamanager_config.fps = 2
    config.save_config()
    datamanager_config.train_num_rays_per_batch = 256
    # Both C++ extensions built and loaded before the tracker starts, so that a build (an outdated cache) does not
    # fall inside the stream's time either (a rebuild took 60 s here and every keyframe came in meanwhile).
    from nerfvo_method.hashgrid.extension import load_extension
    from tracker.native_kernels import load_kernels

    load_extension()
    load_kernels()
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    server = trainer.viewer_state.viser_server
    # Chromium's virtual time runs its 20 s budget in about half a second of real time, so the page stays connected
    # for well under a second: the connection is recorded when it opens, not looked for by polling.
    connections = []
    server.on_client_connect(lambda client: connections.append(client.client_id))
    errors = []

    def train():
        try:
            trainer.train()
        except BaseException as err:  # noqa: BLE001
            errors.append(err)

    thread = threading.Thread(target=train, daemon=True)
    thread.start()
    shot = tmp_path / "viewer.png"
    browser = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--screenshot={shot}", "--virtual-time-budget=20000",
                                f"http://127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    counts = []
    deadline = time.monotonic() + 240
    while thread.is_alive() and time.monotonic() < deadline:
        counts.append(len(_frustums(server)))
        time.sleep(0.2)
    thread.join(timeout=5)
    try:
        browser.wait(timeout=90)
    finally:
        browser.kill()
    assert not errors, errors
    # nerfstudio's move of its own training-camera frustums, called after renders while a browser is connected, must
    # not trip over there being none (it indexed the camera optimizer with an empty float tensor: an IndexError)
    trainer.viewer_state.update_camera_poses()
    store = trainer.pipeline.datamanager.store
    frustums = _frustums(server)
    assert len(frustums) == store.count >= 3
    assert counts[0] < store.count  # keyframes appeared while the run went on, as they streamed in
    # each frustum stands at its keyframe's refined pose (the viewer's scale)
    refined = opencv_to_nerfstudio(trainer.pipeline.datamanager.scene_transform.poses_to_nerf(
        trainer.pipeline.refined_world_from_cam()))
    for slot in range(store.count):
        handle = frustums[f"/nerfvo/keyframes/{int(store.frame_index[slot]):06d}"]
        assert np.allclose(handle.position, refined[slot, :3, 3] * VISER_SCALE, atol=1e-4)
    names = server.scene._handle_from_node_name
    assert TRAJECTORY in names and PATCHES in names
    assert trainer.pipeline.live_view.keyframes.value == str(store.count)
    if browser.returncode != 0 and not shot.exists():
        output = browser.stdout.read().decode(errors="replace")
        pytest.skip(f"chromium could not run on this machine (exit {browser.returncode}): {output[-800:]}")
    assert connections, ("the browser never connected to the viewer: "
                         + browser.stdout.read().decode(errors="replace")[-2000:])
    image = cv2.imread(str(shot))
    assert image is not None, browser.stdout.read().decode(errors="replace")[-2000:]
    assert image.std() > 5  # not a blank page
    trainer.shutdown()  # stops the training viewer's server

    # ns-viewer on the finished run: nerfstudio draws every keyframe, the live view adds trajectory and patches
    from nerfstudio.utils.eval_utils import eval_setup
    from nerfstudio.viewer.viewer import Viewer

    run = trainer.base_dir
    loaded, pipeline, _, _ = eval_setup(run / "config.yml", test_mode="test")
    loaded.viewer.websocket_port = _free_port()
    viewer = Viewer(loaded.viewer, log_filename=tmp_path / "viewer_log.txt", datapath=run, pipeline=pipeline)
    try:
        viewer.init_scene(train_dataset=pipeline.datamanager.train_dataset, train_state="completed",
                          eval_dataset=pipeline.datamanager.eval_dataset)
        assert len(viewer.camera_handles) == store.count
        replayed = viewer.viser_server.scene._handle_from_node_name
        assert TRAJECTORY in replayed and PATCHES in replayed
        assert pipeline.live_view.keyframes.value == str(store.count)
    finally:
        viewer.viser_server.stop()

"""The pose view: a test image (from the folder or uploaded) with the predicted template wireframe
(and the true one when labelled), its score and error, and the predicted camera relative to the
template in 3D. Scene paths: ``/pose/template``, ``/pose/predicted``, ``/pose/truth``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
import viser

from uns_pose.geometry.transforms import rigid_part
from viewer.pose_state import PREDICTED_COLOR, TRUE_COLOR, PoseState, add_upload, describe, overlay, predict, true_camera_from_learned

NO_IMAGE = "(no test images: upload one)"


@dataclass
class PosePanel:
    """The pose panel's handles."""

    image: viser.GuiDropdownHandle
    upload: viser.GuiUploadButtonHandle
    overlay: viser.GuiImageHandle
    info: viser.GuiMarkdownHandle


def _frustum(server: viser.ViserServer, name: str, camera_from_object: np.ndarray, K: np.ndarray, hw: tuple, image: np.ndarray | None,
             color, scale: float) -> None:
    pose = rigid_part(np.linalg.inv(camera_from_object))
    h, w = hw
    server.scene.add_camera_frustum(name, fov=2 * math.atan(h / 2 / K[1, 1]), aspect=w / h, scale=scale, image=image,
                                    wxyz=viser.transforms.SO3.from_matrix(pose[:3, :3]).wxyz, position=pose[:3, 3], color=color)


def draw_pose(server: viser.ViserServer, state: PoseState, panel: PosePanel) -> None:
    """Show the selected image's overlay, its text and the cameras (drawing only)."""
    if state.selected is None:
        return
    item = state.images[state.selected]
    template = state.checkpoint.template
    thumb = item.image[::max(1, item.image.shape[1] // 160), ::max(1, item.image.shape[1] // 160)]
    with server.atomic():
        panel.overlay.image = overlay(state, item)
        panel.info.content = describe(item) + "  \ngreen: predicted" + ("; magenta: ground truth" if item.label is not None else "")
        scale = 0.3 * template.diameter
        p = item.prediction
        if p is not None and p.score > -1:
            _frustum(server, "/pose/predicted", p.camera_from_object, item.K, item.image.shape[:2], thumb, PREDICTED_COLOR, scale)
        else:
            server.scene.remove_by_name("/pose/predicted")
        truth = true_camera_from_learned(state, item)
        if truth is not None:
            _frustum(server, "/pose/truth", truth, item.K, item.image.shape[:2], None, TRUE_COLOR, scale)
        else:
            server.scene.remove_by_name("/pose/truth")


def build_pose_panel(server: viser.ViserServer, state: PoseState, submit, on_selected) -> PosePanel:
    """Controls of the pose view; a prediction runs on the worker (``submit``), then ``on_selected()``."""
    options = state.order or [NO_IMAGE]
    image = server.gui.add_dropdown("Test image", options, initial_value=options[0])
    upload = server.gui.add_upload_button("Upload an image", mime_type="image/*")
    shown = server.gui.add_image(np.zeros((8, 8, 3), np.uint8), label="pose overlay")
    info = server.gui.add_markdown("Pick a test image or upload one; its pose is estimated on selection.")
    panel = PosePanel(image, upload, shown, info)
    template = state.checkpoint.template
    mesh = trimesh.Trimesh(template.vertices, template.faces, process=False)
    mesh.visual.vertex_colors = np.tile([180, 180, 190, 255], (len(template.vertices), 1)).astype(np.uint8)
    server.scene.add_mesh_trimesh("/pose/template", mesh)  # once: the cameras move around it

    def show(name: str, switch: bool = True) -> None:
        if name == NO_IMAGE:
            return
        predict(state, name)
        draw_pose(server, state, panel)
        if switch:
            on_selected()

    @image.on_update
    def _(_event) -> None:
        name = image.value
        submit("pose", lambda: show(name))

    @upload.on_upload
    def _(_event) -> None:
        file = upload.value

        def job() -> None:
            item = add_upload(state, file.name, file.content)
            image.options = state.order
            image.value = item.name  # fires the selection callback, which predicts and draws

        submit("pose", job)

    submit("pose", lambda: show(options[0], switch=False))  # the first image is ready when the user turns to it
    return panel

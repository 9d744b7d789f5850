"""The pose view: a test image (from the folder or uploaded) with the predicted template's outline
and axes (and the true outline when labelled), its score and error, and the predicted camera
relative to the template in 3D. Scene paths: ``/pose/template``, ``/pose/template_axes``,
``/pose/labels/<name>``, ``/pose/predicted``, ``/pose/truth``."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh
import viser

from uns_pose.geometry.transforms import image_axes, rigid_part
from uns_pose.pose.overlay import AXIS_COLORS
from viewer.pose_state import PREDICTED_COLOR, TRUE_COLOR, PoseState, add_upload, describe_in, overlay, predict, true_camera_from_learned

NO_IMAGE = "(no test images: upload one)"


@dataclass(kw_only=True)
class PosePanel:
    """The pose panel's handles."""

    image: viser.GuiDropdownHandle
    upload: viser.GuiUploadButtonHandle
    truth: viser.GuiCheckboxHandle
    """Show the ground-truth outline and camera (labelled images only)."""
    overlay: viser.GuiImageHandle
    info: viser.GuiMarkdownHandle
    frame: Callable[[list | None], None]
    """``frame(clients)``: point those clients' 3D views (None: every client's) at the template and the selected image's cameras."""
    labels: dict = field(default_factory=dict)
    """{name: LabelHandle} of the scene's labels on screen ("forward", "up", "predicted", "truth")."""


CAMERA_LABELS = {"predicted": "predicted camera", "truth": "true camera"}


def add_template_axes(server: viser.ViserServer, name: str, center: np.ndarray, axes: np.ndarray, length: float) -> dict:
    """Arrows from ``center`` (3,) along the rows of ``axes`` (3, 3: forward, left, up; the overlay's
    colours), ``length`` long, with "forward" and "up" labels at their tips; returns {label: handle}."""
    tips = center + length * axes
    server.scene.add_arrows(f"{name}/arrows", np.stack([np.tile(center, (3, 1)), tips], 1), np.array(AXIS_COLORS, np.uint8),
                            shaft_radius=0.015 * length, head_radius=0.05 * length, head_length=0.12 * length)
    return {label: server.scene.add_label(f"{name}/{label}", f"template {label}", position=tips[i] + 0.05 * length * axes[i],
                                          anchor="bottom-center")
            for i, label in ((0, "forward"), (2, "up"))}


def _frustum(server: viser.ViserServer, name: str, camera_from_object: np.ndarray, K: np.ndarray, hw: tuple, image: np.ndarray | None,
             color, scale: float):
    """A camera frustum at the camera's pose in the template's frame, and its label above it; returns the label's handle."""
    pose = rigid_part(np.linalg.inv(camera_from_object))
    h, w = hw
    server.scene.add_camera_frustum(f"/pose/{name}", fov=2 * math.atan(h / 2 / K[1, 1]), aspect=w / h, scale=scale, image=image,
                                    wxyz=viser.transforms.SO3.from_matrix(pose[:3, :3]).wxyz, position=pose[:3, 3], color=color)
    camera_up = -pose[:3, 1]  # OpenCV: the image's y points down
    return server.scene.add_label(f"/pose/labels/{name}", CAMERA_LABELS[name], position=pose[:3, 3] + 0.8 * scale * camera_up,
                                  anchor="bottom-center")


def draw_pose(server: viser.ViserServer, state: PoseState, panel: PosePanel) -> list[np.ndarray]:
    """Show the selected image's overlay, its text and the cameras (drawing only); returns the
    (4, 4) camera_from_object of the cameras shown."""
    if state.selected is None:
        return []
    item = state.images[state.selected]
    template = state.checkpoint.template
    thumb = item.image[::max(1, item.image.shape[1] // 160), ::max(1, item.image.shape[1] // 160)]
    show_truth = panel.truth.value
    with server.atomic():
        panel.overlay.image = overlay(state, item, show_truth=show_truth)
        legend = "green: the predicted template's outline, with its axes (red forward, green left, blue up); yellow: the detected box"
        if item.label is not None and show_truth:
            legend += "; magenta: ground truth (the true outline)"
        panel.info.content = describe_in(state, item) + "  \n" + legend
        scale = 0.3 * template.diameter
        p = item.prediction
        cameras = []
        if p is not None and p.score > -1:
            panel.labels["predicted"] = _frustum(server, "predicted", p.camera_from_object, item.K, item.image.shape[:2], thumb,
                                                 PREDICTED_COLOR, scale)
            cameras.append(p.camera_from_object)
        else:
            _remove_camera(server, panel, "predicted")
        truth = true_camera_from_learned(state, item) if show_truth else None
        if truth is not None:
            cameras.append(truth)
            panel.labels["truth"] = _frustum(server, "truth", truth, item.K, item.image.shape[:2], None, TRUE_COLOR, scale)
        else:
            _remove_camera(server, panel, "truth")
    return cameras


def _remove_camera(server: viser.ViserServer, panel: PosePanel, name: str) -> None:
    server.scene.remove_by_name(f"/pose/{name}")
    server.scene.remove_by_name(f"/pose/labels/{name}")
    panel.labels.pop(name, None)


PANEL_SHARE = 0.3
"""The share of the view's width the control panel may cover, on its right: framing keeps everything left of it."""


def frame_view(server: viser.ViserServer, center: np.ndarray, up: np.ndarray, diameter: float,
               camera_from_object: list[np.ndarray], clients: list | None = None, points: Sequence[np.ndarray] = ()) -> None:
    """Point the 3D view of ``clients`` (None: every client) at the template (centre and up (3,),
    canonical frame) from beside the cameras ((4, 4) each), just far enough back that the template,
    the cameras and ``points`` (3,) each (their labels) fall inside each client's view, left of the panel."""
    centres = [rigid_part(np.linalg.inv(T))[:3, 3] for T in camera_from_object]
    side = np.mean(centres, 0) - center if centres else np.array([1.0, -1.0, 0.6])
    side = side / (np.linalg.norm(side) or 1.0)
    up = np.asarray(up, float) / np.linalg.norm(up)
    direction = side + 0.8 * np.cross(up, side) + 0.6 * up  # beside and above the cameras' side
    direction = direction / np.linalg.norm(direction)
    # The template's bounding sphere as six points about its centre, then what else must be seen.
    sphere = center + 0.5 * diameter * np.concatenate([np.eye(3), -np.eye(3)])
    seen = np.concatenate([sphere, np.reshape(np.asarray([*centres, *points], float), (-1, 3))])
    for client in server.get_clients().values() if clients is None else clients:
        # The view's roll follows the client's own up, which need not be the template's.
        distance = framing_distance(center, direction, np.asarray(client.camera.up_direction, float), seen, client.camera.fov,
                                    client.camera.aspect)
        point_cameras(server, center + distance * direction, center, [client])


def framing_distance(center: np.ndarray, direction: np.ndarray, up: np.ndarray, points: np.ndarray, fov: float, aspect: float,
                     border: float = 0.05) -> float:
    """The smallest distance (a 5 % ladder) from ``center`` along the unit ``direction`` at which a
    camera looking at ``center`` with ``up`` (3,), vertical field of view ``fov`` (radians) and
    ``aspect`` (width / height) sees every one of ``points`` (N, 3) at least ``border`` of the view
    inside its edges and left of the panel (:data:`PANEL_SHARE`)."""
    right, down, forward = image_axes(-direction, up)
    tan_v = math.tan(fov / 2)
    tan_h = aspect * tan_v
    reach = max(float(np.max(np.linalg.norm(points - center, axis=1))), 1e-6)
    distance = 1.2 * reach
    for _ in range(200):  # 1.05^200: 17,000 reaches, whatever the points
        rel = points - (center + distance * direction)
        z = rel @ forward
        if np.all(z > 0):
            u = 0.5 + 0.5 * (rel @ right) / (z * tan_h)  # 0 left edge, 1 right edge
            v = 0.5 + 0.5 * (rel @ down) / (z * tan_v)
            if np.all((u >= border) & (u <= 1 - PANEL_SHARE - border) & (v >= border) & (v <= 1 - border)):
                break
        distance *= 1.05
    return distance


def point_cameras(server: viser.ViserServer, position: np.ndarray, look_at: np.ndarray, clients: list | None = None) -> None:
    """Move the 3D view of ``clients`` (None: every client) to ``position`` (3,), looking at ``look_at`` (3,)."""
    for client in server.get_clients().values() if clients is None else clients:
        with client.atomic():  # position first: viser moves look_at along with a new position
            client.camera.position = position
            client.camera.look_at = look_at


def build_pose_panel(server: viser.ViserServer, state: PoseState, submit, on_selected) -> PosePanel:
    """Controls of the pose view; a prediction runs on the worker (``submit``), then ``on_selected()``
    (which shows the view and frames it, :meth:`PosePanel.frame`)."""
    options = state.order or [NO_IMAGE]
    image = server.gui.add_dropdown("Test image", options, initial_value=options[0])
    upload = server.gui.add_upload_button("Upload an image", mime_type="image/*")
    truth = server.gui.add_checkbox("Show ground truth", initial_value=True, hint="magenta wireframe and camera, labelled images only")
    shown = server.gui.add_image(np.zeros((8, 8, 3), np.uint8), label="pose overlay")
    info = server.gui.add_markdown("Pick a test image or upload one; its pose is estimated on selection.")
    template = state.checkpoint.template
    cameras: list = []  # those of the image shown, for framing

    def frame(clients: list | None = None) -> None:
        frame_view(server, template.center, template.up, template.diameter, cameras, clients,
                   [label.position for label in panel.labels.values()])

    panel = PosePanel(image=image, upload=upload, truth=truth, overlay=shown, info=info, frame=frame)
    mesh = trimesh.Trimesh(template.vertices, template.faces, process=False)
    mesh.visual.vertex_colors = np.tile([180, 180, 190, 255], (len(template.vertices), 1)).astype(np.uint8)
    server.scene.add_mesh_trimesh("/pose/template", mesh)  # once: the cameras move around it
    panel.labels.update(add_template_axes(server, "/pose/template_axes", template.center, template.axes, 0.7 * template.diameter))

    def show(name: str, switch: bool = True) -> None:
        if name == NO_IMAGE:
            return
        predict(state, name)
        cameras[:] = draw_pose(server, state, panel)
        if switch:  # the user chose it: show the pose scene, framed on the template and the cameras
            on_selected()

    @image.on_update
    def _(_event) -> None:
        name = image.value
        submit("pose", lambda: show(name))

    @truth.on_update
    def _(_event) -> None:
        submit("pose", lambda: draw_pose(server, state, panel))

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

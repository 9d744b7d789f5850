"""The pose template: the reference mesh, subdivided so that the pose model has vertices everywhere."""

import numpy as np
import pytest
import trimesh

from uns_pose.geometry.transforms import diameter
from uns_pose.pose.overlay import draw_wireframe, outline_edges
from uns_pose.pose.template import Template, subdivide
from uns_pose.reconstruct.alpha_shape import is_closed_manifold


def _long_thin_box() -> trimesh.Trimesh:
    """12 faces whose longest edges are most of the diameter, like a decimated alignment mesh."""
    return trimesh.creation.box(extents=(2.0, 0.3, 0.2))


def test_subdivision_bounds_every_edge_and_keeps_the_surface():
    mesh = _long_thin_box()
    max_edge = 0.06 * diameter(mesh.vertices)
    v, f = subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces), max_edge)
    edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=-1)
    assert edges.max() <= max_edge + 1e-9
    assert len(v) > 10 * len(mesh.vertices)
    # every new vertex lies on the box's surface, and the old ones are kept
    half = np.array([1.0, 0.15, 0.1])
    assert np.abs(np.abs(v / half).max(1) - 1).max() < 1e-9
    assert {tuple(p) for p in np.round(mesh.vertices, 9)} <= {tuple(p) for p in np.round(v, 9)}
    assert is_closed_manifold(f)
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(mesh.volume)


def test_a_mesh_finer_than_asked_is_left_alone_and_a_bad_edge_is_refused():
    mesh = _long_thin_box()
    v, f = subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces), 10.0)
    assert np.array_equal(v, mesh.vertices) and np.array_equal(f, mesh.faces)
    with pytest.raises(ValueError, match="max_edge"):
        subdivide(np.asarray(mesh.vertices), np.asarray(mesh.faces), 0.0)


def test_the_wireframe_of_a_subdivided_template_is_the_coarse_meshs_outline():
    box = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    coarse = outline_edges(np.asarray(box.vertices), np.asarray(box.faces))
    assert len(coarse) == 12  # the box's edges; the face diagonals lie in flat sides
    v, f = subdivide(np.asarray(box.vertices), np.asarray(box.faces), 0.3)
    fine = outline_edges(v, f)
    # every drawn segment lies on one of the box's 12 edges: two coordinates at their extremes
    half = np.array([1.0, 0.5, 0.5])
    on_extremes = (np.abs(np.abs(v[fine]) - half) < 1e-9).all(1)  # (E, 3) per endpoint pair
    assert (on_extremes.sum(1) >= 2).all()
    assert len(fine) > len(coarse)
    K = np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]])
    pose = np.eye(4)
    pose[2, 3] = 5.0
    blank = np.zeros((128, 128, 3), np.uint8)
    drawn = [(draw_wireframe(blank, pose, K, *mesh).sum(-1) > 0).sum() for mesh in ((box.vertices, box.faces), (v, f))]
    assert drawn[1] == pytest.approx(drawn[0], rel=0.1)  # the same picture, not a mesh of lines


@pytest.mark.parametrize("edge", [0.0, -0.1, 0.001, 2.0])
def test_a_template_edge_outside_its_range_is_refused_in_one_line(tmp_path, edge):
    from uns_pose.errors import UnsPoseError
    from uns_pose.layout import CategoryLayout
    from uns_pose.pose.template import load_template

    with pytest.raises(UnsPoseError, match=f"template edge {edge}: expected a fraction"):
        load_template(tmp_path, CategoryLayout(tmp_path, "car"), edge)


def test_pose_overlay_outlines_the_silhouette_draws_the_axes_and_clips_the_box():
    from uns_pose.pose.overlay import AXIS_COLORS, draw_axes, draw_box, draw_silhouette

    box = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    K = np.array([[100.0, 0, 64], [0, 100, 64], [0, 0, 1]])
    pose = np.eye(4)
    pose[2, 3] = 6.0
    blank = np.zeros((128, 128, 3), np.uint8)
    outline = draw_silhouette(blank, pose, K, np.asarray(box.vertices), np.asarray(box.faces)).sum(-1) > 0
    # The box's front face spans x in [64 - 100/6, 64 + 100/6] at depth 5.5..6.5: only its border is drawn, not its inside.
    assert outline[64, 64 - 18 : 64 - 14].any() and not outline[60:68, 60:68].any()
    axes = draw_axes(blank, pose, K, np.zeros(3), np.eye(3))
    # x points right in the image (the camera looks along +z), so red pixels lie right of the centre.
    red = (axes == AXIS_COLORS[0]).all(-1)
    assert red[:, 70:].any() and not red[:, :58].any()
    # The template's frame: forward and left horizontal, up its up; right-handed.
    template = Template(np.zeros((1, 3)), np.zeros((0, 3), int), np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5]),
                        np.zeros(3), 1.0, "v")
    forward, left, up = template.axes
    np.testing.assert_allclose(template.axes @ template.axes.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(forward, left), up, atol=1e-12)
    np.testing.assert_allclose(up, template.up)
    clipped = draw_box(blank, (-20, -10, 60, 200)).sum(-1) > 0
    assert clipped[0, 10] and clipped[127, 10] and clipped[50, 0]  # the edges off the image are drawn along its border

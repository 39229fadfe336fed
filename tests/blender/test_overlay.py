"""Overlay batches, built headless: rest positions, reach circles, footholds, trend, support polygon."""

import math

import bpy
import numpy as np
import pytest
from mathutils import Euler, Matrix, Vector

from procedural_legs.blender import creatures, ops, overlay, preview

ALL = ("show_rest", "show_reach", "show_footholds", "show_trend", "show_support")

WALK = {
    "footholds": [(0.5, 0.3, 0.0), (-0.5, 0.3, 0.0), (0.5, -0.3, float("nan"))],  # a NaN point is dropped
    "trend": ((0.0, 0.0, 0.3), (0.0, 0.4, 0.0)),
    "support": [(0.5, 0.3, 0.0), (-0.5, 0.3, 0.0), (0.0, -0.4, 0.0)],
}


@pytest.fixture
def rig():
    obj, _ = creatures.build_creature("HEXAPOD", rotation_mode="YXZ")
    ops.detect_legs(obj)
    for name in ALL:
        setattr(obj.procedural_legs, name, True)
    return obj


def test_every_batch_with_its_shape(rig):
    batches = overlay.build_batches(rig, WALK)
    assert list(batches) == ["support", "reach", "trend", "rest", "footholds"]
    assert batches["rest"].primitive == "POINTS" and batches["rest"].coords.shape == (6, 3)
    assert batches["reach"].coords.shape == (6 * 2 * overlay.CIRCLE_SEGMENTS, 3)
    assert batches["footholds"].coords.shape == (2, 3)
    assert batches["support"].coords.shape == (6, 3)  # three closing segments
    assert batches["trend"].coords.shape == (6, 3)  # shaft and two head strokes
    assert np.allclose(batches["trend"].coords[1], (0.0, 0.4, 0.3))
    for batch in batches.values():
        assert batch.coords.dtype == np.float32 and batch.coords.flags["C_CONTIGUOUS"] and len(batch.color) == 4
        if batch.primitive == "LINES":
            assert len(batch.coords) % 2 == 0


@pytest.mark.parametrize("toggle,name", [("show_rest", "rest"), ("show_reach", "reach"),
                                         ("show_footholds", "footholds"), ("show_trend", "trend"),
                                         ("show_support", "support")])
def test_each_batch_toggles(rig, toggle, name):
    setattr(rig.procedural_legs, toggle, False)
    batches = overlay.build_batches(rig, WALK)
    assert name not in batches and len(batches) == 4


def test_reach_circles_follow_the_scaled_rotated_object_and_the_posed_body_in_world_units(rig):
    rig.location, rig.rotation_euler, rig.scale = (1.0, 2.0, 0.5), (0.0, 0.0, 0.8), (2.0, 2.0, 2.0)
    rig.pose.bones["body"].location = (0.0, 0.0, 0.1)  # the body bone moves away from its rest
    bpy.context.view_layer.update()
    leg = rig.procedural_legs.legs[0]
    batches = overlay.build_batches(rig, None)
    offset = np.array(rig.pose.bones["body"].matrix) @ np.linalg.inv(np.array(rig.data.bones["body"].matrix_local))
    expected = np.array(rig.matrix_world) @ offset @ np.append(leg.rest_position, 1.0)
    assert np.allclose(batches["rest"].coords[0], expected[:3], atol=1e-5)
    ring = batches["reach"].coords[: 2 * overlay.CIRCLE_SEGMENTS]
    radii = np.linalg.norm(ring - expected[:3], axis=1)
    # reach is in world units, as the walk reads it (the object's scale of 2 left out), across the body's up
    assert np.allclose(radii, leg.reach, atol=1e-5) and np.allclose(ring[:, 2], expected[2], atol=1e-6)


def test_the_reach_circle_of_an_fbx_import_lies_on_the_ground(rig):
    # A Y-up armature in centimetres under a 90 degree turn about X and a scale of 0.01 (its data the inverse):
    # the circle is the reach in metres, flat on the ground, as on its untransformed twin.
    leg = rig.procedural_legs.legs[0]
    before = overlay.build_batches(rig, None)["reach"].coords
    matrix = Euler((math.pi / 2, 0.0, 0.0)).to_matrix().to_4x4() @ Matrix.Diagonal((0.01, 0.01, 0.01, 1.0))
    rig.data.transform(matrix.inverted())
    rig.matrix_world = matrix
    leg.rest_position = matrix.inverted() @ Vector(leg.rest_position)
    rig.procedural_legs.up_axis = "Y"  # what Detect Legs sets on the import (this rig was set up before it)
    bpy.context.view_layer.update()
    after = overlay.build_batches(rig, None)["reach"].coords
    ring = after[: 2 * overlay.CIRCLE_SEGMENTS]
    assert np.allclose(np.linalg.norm(ring - ring.mean(axis=0), axis=1), leg.reach, atol=1e-5)
    assert np.ptp(ring[:, 2]) < 1e-5
    assert np.allclose(after[: len(ring)], before[: len(ring)], atol=1e-5)


def test_walk_data_comes_from_the_preview_and_none_skips_it(rig, monkeypatch):
    assert set(overlay.build_batches(rig)) == {"rest", "reach"}  # the preview has walked nothing yet
    monkeypatch.setattr(preview, "latest_overlay_data", lambda obj: WALK if obj == rig else None, raising=False)
    assert set(overlay.build_batches(rig)) == {"rest", "reach", "footholds", "trend", "support"}
    monkeypatch.delattr(preview, "latest_overlay_data", raising=False)
    assert set(overlay.build_batches(rig)) == {"rest", "reach"}


def test_disabled_legs_and_bad_values_are_left_out(rig):
    legs = rig.procedural_legs.legs
    legs[0].enabled = False
    legs[1].reach = float("nan")
    batches = overlay.build_batches(rig, {"trend": ((0, 0, 0), (0, 0, 0)), "support": [(0, 0, 0)]})
    assert batches["rest"].coords.shape == (4, 3)
    assert set(batches) == {"rest", "reach"}  # a zero trend and a one-point polygon draw nothing


def test_helpers():
    circle = overlay.circle_lines(np.array([1.0, 0.0, 0.0]), 0.5, segments=4)
    assert circle.shape == (8, 3) and np.allclose(np.linalg.norm(circle - (1, 0, 0), axis=1), 0.5)
    arrow = overlay.arrow_lines((0, 0, 0), (0, 0, 2.0))  # straight up: the head still has a side
    assert arrow.shape == (6, 3) and np.all(np.isfinite(arrow))
    assert math.isclose(float(np.linalg.norm(arrow[1])), 2.0)


def test_no_draw_handler_in_background_and_draw_is_guarded(rig):
    assert bpy.app.background and not overlay.draw_handler_registered()
    bpy.context.view_layer.objects.active = rig
    overlay._draw()  # returns before touching gpu


def test_footholds_and_support_from_a_real_live_preview_walk(rig):
    mesh = bpy.data.meshes.new("Ground")
    mesh.from_pydata([(-9, -9, 0), (9, -9, 0), (9, 9, 0), (-9, 9, 0)], [], [(0, 1, 2, 3)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Ground", mesh))
    bpy.context.view_layer.objects.active = rig
    settings = rig.procedural_legs
    settings.preview_walk = True
    settings.live_preview = True
    for frame in range(1, 12):
        bpy.context.scene.frame_set(frame)
    batches = overlay.build_batches(rig)
    assert batches["footholds"].coords.shape == (6, 3)
    assert len(batches["support"].coords) >= 6 and np.all(np.isfinite(batches["support"].coords))
    settings.live_preview = False

"""action_api: the same keys through the legacy (4.2/4.3) and the layered, slotted (4.4+) Action APIs.

The suite runs on bpy 5.0 (layered only) and 4.2 (legacy only), so each path is exercised there."""

import bpy
import numpy as np
import pytest

from procedural_legs.blender import action_api, bake_keys


def empty(name="Thing"):
    obj = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def test_the_path_follows_the_version():
    assert action_api.LAYERED == (bpy.app.version >= (4, 4, 0))
    assert action_api.api_name() == ("layered" if bpy.app.version >= (4, 4, 0) else "legacy")


def test_curves_of_one_group_share_it():
    obj = empty()
    target = action_api.new_action("Grouped", id_name=obj.name)
    curves = [action_api.new_fcurve(target, "location", i, "Object Transforms") for i in range(3)]
    curves.append(action_api.new_fcurve(target, "scale", 0, "Other"))
    groups = (action_api._channelbag(target) if action_api.LAYERED else target.action).groups
    assert sorted(g.name for g in groups) == ["Object Transforms", "Other"]
    assert [c.group.name for c in curves] == ["Object Transforms"] * 3 + ["Other"]


def test_new_action_curves_keys_and_assignment():
    obj = empty()
    target = action_api.new_action("Moves", id_name=obj.name)
    assert target.action.name == "Moves"
    curve = action_api.new_fcurve(target, "location", 2, "Object Transforms")
    bake_keys.write_fcurve(curve, np.array([1.0, 11.0]), np.array([0.0, 2.0]), "LINEAR")
    assert curve.group.name == "Object Transforms"
    assert [(fc.data_path, fc.array_index) for fc in action_api.fcurves(target)] == [("location", 2)]
    action_api.assign(obj, target)
    bpy.context.scene.frame_set(6)
    assert obj.location.z == pytest.approx(1.0)
    now = action_api.assigned(obj)
    assert now.action == target.action
    if action_api.LAYERED:
        assert target.slot is not None and now.slot == target.slot
        assert obj.animation_data.action_slot.identifier == "OBThing"
        assert action_api.find_slot(target.action, "OBThing") == target.slot
        channelbag = target.action.layers[0].strips[0].channelbag(target.slot)
        assert [fc.data_path for fc in channelbag.fcurves] == ["location"]
    else:
        assert target.slot is None and now.slot_identifier == ""
        assert [fc.data_path for fc in target.action.fcurves] == ["location"]
        assert action_api.find_slot(target.action, "OBThing") is None


def test_names_never_replace_existing_actions():
    existing = bpy.data.actions.new("Walk")
    existing.use_fake_user = True
    target = action_api.new_action("Walk")
    assert target.action is not existing and target.action.name == "Walk.001"


def test_reading_an_action_made_by_blender():
    obj = empty()
    obj.keyframe_insert("rotation_euler", index=1, frame=3)
    target = action_api.assigned(obj)
    assert [(fc.data_path, fc.array_index) for fc in action_api.fcurves(target)] == [("rotation_euler", 1)]
    assert action_api.fcurves(None) == []


def test_unassign_and_reassign_with_slot():
    obj = empty()
    obj.keyframe_insert("location", frame=1)
    original = action_api.assigned(obj)
    identifier = original.slot_identifier
    action_api.assign(obj, None)
    assert obj.animation_data.action is None
    action_api.assign(obj, action_api.Target(original.action, action_api.find_slot(original.action, identifier)))
    assert action_api.assigned(obj).action == original.action
    assert action_api.assigned(obj).slot_identifier == identifier


def test_nla_strip_plays_its_slot():
    obj = empty()
    target = action_api.new_action("Strip", id_name=obj.name)
    curve = action_api.new_fcurve(target, "location", 0)
    bake_keys.write_fcurve(curve, np.array([1.0, 5.0]), np.array([0.0, 4.0]))
    track = action_api.push_to_nla(obj, target, "Baked", 1)
    assert track.name == "Baked" and track.strips[0].action == target.action
    if action_api.LAYERED:
        assert track.strips[0].action_slot == target.slot
    bpy.context.scene.frame_set(3)
    assert obj.location.x == pytest.approx(2.0)


def test_remove_action():
    target = action_api.new_action("Gone")
    action_api.remove_action(target)
    assert "Gone" not in bpy.data.actions
    action_api.remove_action(target)  # twice is harmless


def test_bezier_keys_get_auto_clamped_handles():
    obj = empty()
    target = action_api.new_action("Smooth", id_name=obj.name)
    curve = action_api.new_fcurve(target, "location", 0)
    bake_keys.write_fcurve(curve, np.array([1.0, 5.0, 9.0]), np.array([0.0, 1.0, 0.0]), "BEZIER")
    points = curve.keyframe_points
    assert [p.interpolation for p in points] == ["BEZIER"] * 3
    assert [p.handle_left_type for p in points] == ["AUTO_CLAMPED"] * 3
    assert curve.evaluate(5.0) == pytest.approx(1.0) and 0.0 < curve.evaluate(3.0) < 1.0

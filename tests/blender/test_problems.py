"""The problems box: renamed or deleted bones, detached chains, unreachable rest positions, NaN, no ground."""

import bpy
import pytest

from procedural_legs.blender import creatures, ops, problems, ui


def _ground(name="Ground", collection=None):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


@pytest.fixture
def rig():
    obj, _ = creatures.build_creature("HEXAPOD")
    bpy.context.view_layer.objects.active = obj
    ops.detect_legs(obj)
    _ground()
    return obj


def _codes(obj):
    return [(p.leg_index, p.code) for p in problems.find_problems(obj)]


def test_a_fresh_detected_setup_has_no_problem(rig):
    assert problems.find_problems(rig) == []
    assert all(problems.leg_problems(rig, i) == [] for i in range(6))


def test_renamed_bone_shows_for_its_leg_only(rig):
    rig.data.bones["leg1_3.L"].name = "claw.L"
    assert _codes(rig) == [(0, problems.MISSING_BONE)]
    (problem,) = problems.leg_problems(rig, 0)
    assert "'leg1_3.L' is missing" in problem.message and "leg1_3.L" in problem.message
    assert problems.leg_problems(rig, 1) == []
    rig.procedural_legs.legs[0].tip_bone = "claw.L"  # pointing the leg at the new name fixes it
    assert problems.find_problems(rig) == []


def test_deleted_middle_bone_shows_even_though_the_chain_still_resolves(rig):
    bpy.ops.object.mode_set(mode="EDIT")
    rig.data.edit_bones.remove(rig.data.edit_bones["leg2_2.R"])
    bpy.ops.object.mode_set(mode="OBJECT")
    found = problems.leg_problems(rig, 3)
    assert [p.code for p in found] == [problems.MISSING_BONE] and "'leg2_2.R' is missing" in found[0].message
    assert [i for i, _ in _codes(rig)] == [3]


def test_deleted_body_bone_and_detached_chains(rig):
    rig.procedural_legs.body_bone = "leg1_1.L"
    codes = _codes(rig)
    assert codes == [(i, problems.NOT_ATTACHED) for i in range(6)]
    assert "part of the leg" in problems.leg_problems(rig, 0)[0].message
    assert "not attached to the body bone 'leg1_1.L'" in problems.leg_problems(rig, 1)[0].message
    rig.procedural_legs.body_bone = "gone"
    assert _codes(rig) == [(None, problems.MISSING_BONE)]


def test_unreachable_rest_position_nan_and_shared_bones(rig):
    legs = rig.procedural_legs.legs
    legs[1].rest_position = (5.0, 0.0, 0.0)
    legs[2].reach = float("nan")
    legs[4].tip_bone, legs[4].chain_length = "leg3_2.R", 2  # shares leg3_1.R with leg 5 (leg3_3.R)
    rig.procedural_legs.body_smoothing = float("nan")
    found = problems.find_problems(rig)
    assert [(p.leg_index, p.code) for p in found] == [
        (None, problems.NOT_FINITE), (1, problems.UNREACHABLE), (2, problems.NOT_FINITE),
        (4, problems.UNREACHABLE),  # its rest position is still where the left foot was
        (5, problems.SHARED_BONE)]
    assert "farther than the leg's length" in found[1].message and "Reach" in found[2].message
    assert "Smoothing" in found[0].message


def test_reparented_bone_changes_the_chain(rig):
    bpy.ops.object.mode_set(mode="EDIT")
    rig.data.edit_bones["leg2_3.L"].parent = rig.data.edit_bones["leg2_1.L"]
    bpy.ops.object.mode_set(mode="OBJECT")
    assert [p.code for p in problems.leg_problems(rig, 2)] == [problems.BAD_CHAIN]


def test_no_environment_meshes():
    obj, _ = creatures.build_creature("HEXAPOD")
    ops.detect_legs(obj)
    assert _codes(obj) == [(None, problems.NO_ENVIRONMENT)]
    # A mesh parented to the rig is part of the creature, not ground.
    body = _ground("BodyMesh")
    body.parent = obj
    assert _codes(obj) == [(None, problems.NO_ENVIRONMENT)]
    floor = _ground("Floor")
    assert problems.find_problems(obj) == []
    floor.hide_set(True)
    assert _codes(obj) == [(None, problems.NO_ENVIRONMENT)]
    collection = bpy.data.collections.new("Terrain")
    bpy.context.scene.collection.children.link(collection)
    obj.procedural_legs.environment = collection
    (problem,) = problems.find_problems(obj)
    assert "Collection 'Terrain' has no" in problem.message
    _ground("Hill", collection)
    assert problems.find_problems(obj) == []


def test_no_legs_is_a_rig_problem():
    obj, _ = creatures.build_creature("HEXAPOD")
    assert _codes(obj) == [(None, problems.NO_LEGS)]


class _Layout:
    """Stands in for a UILayout: accepts every call, records the labels."""

    def __init__(self, labels):
        self.labels = labels

    def label(self, text="", **_kw):
        self.labels.append(text)

    def __getattr__(self, name):
        def call(*_args, **_kw):
            return _Layout(self.labels)
        return call

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)


def test_panel_lists_the_problems(rig):
    rig.data.bones["leg1_3.L"].name = "claw.L"
    labels = []
    panel = type("Panel", (), {"layout": _Layout(labels)})()
    ui.PROCEDURAL_LEGS_PT_main.draw(panel, bpy.context)
    assert "Problems (1)" in labels
    assert any("'leg1_3.L' is missing" in text for text in labels)
    for cls in (ui.PROCEDURAL_LEGS_PT_leg, ui.PROCEDURAL_LEGS_PT_walk, ui.PROCEDURAL_LEGS_PT_preview,
                ui.PROCEDURAL_LEGS_PT_overlay):
        cls.draw(type("Panel", (), {"layout": _Layout([])})(), bpy.context)

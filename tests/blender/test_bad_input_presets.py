"""Presets load only the settings a preset saves, Restore Previous Action acts only on what the bake recorded,
and an oversized or deeply nested preset file is refused before it is parsed (issue 16, items 5 and 6)."""

from types import SimpleNamespace

import bpy
import pytest
from test_bad_input import all_finite, channels
from test_bake_helpers import make_rig

from procedural_legs.blender import bake, presets, preview

# -- 5. presets load only preset settings; Restore acts only on what the bake recorded ----------------


def _user_nla_track(obj):
    action = bpy.data.actions.new("UserStrip")
    action.use_fake_user = True
    track = obj.animation_data.nla_tracks.new()
    track.name = "UserTrack"
    track.strips.new("UserStrip", 1, action)
    return track


HOSTILE_STATIC = '[["", "name", "Renamed"], ["", "hide_viewport", true], ["", "location", [1e400, 0, 0]]]'


def test_a_preset_holding_bookkeeping_or_live_preview_does_not_apply_them(tmp_path):
    obj = make_rig(frames=(1, 20))
    bake.bake(obj)
    _user_nla_track(obj)
    settings = obj.procedural_legs
    bookkeeping = (settings.bake_nla_track, settings.bake_static_values, settings.bake_previous_slot)
    data = presets.settings_to_dict(settings)
    data["settings"].update(live_preview=True, bake_nla_track="UserTrack", bake_static_values=HOSTILE_STATIC,
                            bake_previous_slot="XX", active_leg_index=3)
    data["legs"][0]["chain_bones"] = "nothing"
    path = tmp_path / "hostile.py"
    presets.write_preset(str(path), data)
    reports = []
    stand_in = SimpleNamespace(filepath=str(path), report=lambda kind, message: reports.append((kind, message)))
    assert presets.PROCEDURAL_LEGS_OT_preset_load.execute(stand_in, bpy.context) == {"FINISHED"}
    assert not settings.live_preview and preview.walk_of(obj) is None
    assert (settings.bake_nla_track, settings.bake_static_values, settings.bake_previous_slot) == bookkeeping
    assert reports[0][0] == {"WARNING"} and "is not a preset setting" in reports[0][1]
    assert settings.legs[0].chain_bones != "nothing"
    assert bake.restore_previous_action(obj) == "HexapodUserAction"
    assert obj.name == "Hexapod" and not obj.hide_viewport
    assert not obj.animation_data.nla_tracks["UserTrack"].mute


def test_restore_acts_only_on_what_the_bake_recorded():
    obj = make_rig(frames=(1, 20))
    bake.bake(obj)
    track = _user_nla_track(obj)
    settings = obj.procedural_legs
    before = channels(obj)
    settings.bake_nla_track = "UserTrack"  # as a script (or an old preset) could have left them
    settings.bake_static_values = HOSTILE_STATIC
    assert bake.restore_previous_action(obj) == "HexapodUserAction"
    assert obj.name == "Hexapod" and not obj.hide_viewport and not track.mute
    assert channels(obj) == before and all_finite(obj)
    # Nothing played from the user's track: a bake that is not playing is not "restored" either.
    settings.bake_nla_track = "UserTrack"
    with pytest.raises(bake.BakeError, match="not playing its bake"):
        bake.restore_previous_action(obj)
    assert not track.mute


# -- 6. oversized or deeply nested preset files --------------------------------------------------------


@pytest.mark.parametrize("body", [
    "-" * 100_000 + "1",
    "[" * 100_000 + "]" * 100_000,
    "{'legs': [], 'settings': {'stride': " + "(" * 5_000 + "1" + ")" * 5_000 + "}}",
    "{'legs': [], 'settings': {}}\n" + "#" * (9 * 1024 * 1024),
], ids=["signs", "lists", "parentheses", "oversized"])
def test_an_oversized_or_deeply_nested_preset_cannot_be_read(tmp_path, body):
    obj = make_rig(frames=(1, 20))
    legs = len(obj.procedural_legs.legs)
    path = tmp_path / "deep.py"
    path.write_text("DATA = " + body + "\n")
    reports = []
    stand_in = SimpleNamespace(filepath=str(path), report=lambda kind, message: reports.append((kind, message)))
    assert presets.PROCEDURAL_LEGS_OT_preset_load.execute(stand_in, bpy.context) == {"CANCELLED"}
    assert reports[0][0] == {"ERROR"} and reports[0][1].startswith("Cannot read the preset: 'deep.py'")
    assert len(obj.procedural_legs.legs) == legs

"""Leg setup presets through Blender's preset system, and the settings <-> plain data conversion that
presets and ``copy_setup`` share.

A preset is a ``.py`` file in ``<user scripts>/presets/procedural_legs/``. It holds the setup as one
literal ``DATA`` dict (legs by bone names, every walk setting) followed by a few lines that apply it to
the active armature, so Blender's own ``script.execute_preset`` can run it. Our menu loads presets with
``procedural_legs.preset_load`` instead, which reads ``DATA`` with ``ast.literal_eval`` (nothing in the
file is executed) and is undoable.

Stored, and the only settings a preset (or ``apply_dict``) ever sets: ``PRESET_SETTINGS`` and ``PRESET_LEG_SETTINGS``
(an allow-list). Not stored: bookkeeping of other features (``bake_*``), ``live_preview`` (a preset never starts a
walk), ``active_leg_index`` and ``environment`` (a collection of the scene, not of the creature). A file holding
them anyway is loaded without them. A file larger than ``MAX_PRESET_BYTES`` or nested deeper than
``MAX_PRESET_DEPTH`` is refused before it is parsed (Python's parser runs out of memory or stack on such files).
"""

import ast
import io
import os
import pprint
import tokenize

import bpy
from bl_operators.presets import AddPresetBase
from bpy.props import StringProperty

from . import problems

PRESET_SUBDIR = "procedural_legs"
FORMAT = 1
# Settings other features keep for themselves (the bake's previous action...): never saved, copied or reset.
BOOKKEEPING_PREFIXES = ("bake_",)
_VALUE_TYPES = {"BOOLEAN", "INT", "FLOAT", "STRING", "ENUM"}
# What a preset saves and loads: the walk's own settings of a creature (a new setting is added here on purpose;
# a leg's chain_bones follows its tip_bone and chain_length by itself).
PRESET_SETTINGS = frozenset({
    "body_bone", "body_height_weight", "body_tilt_weight", "body_smoothing", "max_ray_distance", "slope_limit",
    "surface_mode", "align_feet", "gait", "duty_factor", "stride", "max_airborne", "respect_neighbours", "preview_walk",
    "preview_velocity", "preview_turn_rate", "show_rest", "show_reach", "show_footholds", "show_trend",
    "show_support", "output_mode", "body_control", "spine_bend",
})
PRESET_LEG_SETTINGS = frozenset({
    "name", "enabled", "tip_bone", "chain_length", "rest_position", "reach", "step_height", "step_duration",
    "swing_curve", "upward_bias", "use_pole", "pole_position", "limit_mode", "limit_min_angle", "limit_max_angle",
    "limit_cone_angle", "phase_offset", "side", "group", "target_control", "pole_control",
})
# A preset of a thousand legs is about 700 kB; its literals nest 4 deep (dict, list, dict, tuple).
MAX_PRESET_BYTES = 8 * 1024 * 1024
MAX_PRESET_DEPTH = 32


def _values(group, allowed):
    values = {}
    for prop in group.bl_rna.properties:
        key = prop.identifier
        if key not in allowed or prop.type not in _VALUE_TYPES or prop.is_readonly:
            continue
        value = getattr(group, key)
        if getattr(prop, "is_array", False):
            value = tuple(value)
        elif prop.type == "ENUM" and prop.is_enum_flag:
            value = sorted(value)
        values[key] = value
    return values


def settings_to_dict(settings):
    """Plain data (literals only) of a ``procedural_legs`` settings group: legs by bone names."""
    return {
        "format": FORMAT,
        "settings": _values(settings, PRESET_SETTINGS),
        "legs": [_values(leg, PRESET_LEG_SETTINGS) for leg in settings.legs],
    }


def _assign(group, values, problems, allowed):
    for key, value in values.items():
        if key not in allowed:
            problems.append(f"unknown setting '{key}'" if key not in group.bl_rna.properties
                            else f"'{key}' is not a preset setting (left as it is)")
            continue
        try:
            setattr(group, key, set(value) if group.bl_rna.properties[key].type == "ENUM"
                    and group.bl_rna.properties[key].is_enum_flag else value)
        except (TypeError, ValueError, AttributeError) as error:
            problems.append(f"{key}: {error}")


def apply_dict(settings, data):
    """Replace the legs and settings of ``settings`` with ``data`` (from ``settings_to_dict``).

    Unknown or invalid values are skipped; returns the list of what was skipped."""
    problems = []
    _assign(settings, data.get("settings", {}), problems, PRESET_SETTINGS)
    settings.legs.clear()
    for values in data.get("legs", ()):
        _assign(settings.legs.add(), values, problems, PRESET_LEG_SETTINGS)
    settings.active_leg_index = 0
    return problems


def bone_names(obj):
    """Every bone name the setup of ``obj`` refers to (the legs' chains and controls, the body bone and control),
    sorted."""
    from . import rig

    names = set()
    settings = obj.procedural_legs
    for leg in settings.legs:
        try:
            names.update(rig.chain_bone_names(obj, leg.tip_bone, leg.chain_length))
        except rig.RigError:
            names.add(leg.tip_bone)
        names.update((leg.target_control, leg.pole_control))
    names.update((settings.body_bone, settings.body_control))
    return sorted(n for n in names if n)


_APPLY = '''
obj = bpy.context.object
if obj is None or obj.type != "ARMATURE":
    raise RuntimeError("Select an armature to load a leg preset")
settings = obj.procedural_legs
settings.live_preview = False
for key, value in DATA["settings"].items():
    if key in settings.bl_rna.properties:
        setattr(settings, key, value)
settings.legs.clear()
for values in DATA["legs"]:
    leg = settings.legs.add()
    for key, value in values.items():
        if key in leg.bl_rna.properties:
            setattr(leg, key, value)
settings.active_leg_index = 0
'''


def preset_source(data):
    """Text of a preset file holding ``data``."""
    text = pprint.pformat(data, sort_dicts=True, width=110)
    return "# Procedural Legs leg setup preset\nimport bpy\n\nDATA = " + text + "\n" + _APPLY


def write_preset(filepath, data):
    with open(filepath, "w", encoding="utf-8") as file:
        file.write(preset_source(data))


def _check_nesting(text, name):
    """Raise ValueError when ``text`` nests brackets or unary signs deeper than ``MAX_PRESET_DEPTH`` (read token by
    token: no recursion, whatever the file holds)."""
    depth = signs = 0
    try:
        for token in tokenize.generate_tokens(io.StringIO(text).readline):
            if token.type != tokenize.OP:
                signs = 0
                continue
            if token.string in "([{":
                depth += 1
            elif token.string in ")]}":
                depth -= 1
            signs = signs + 1 if token.string in ("-", "+", "~") else 0
            if depth > MAX_PRESET_DEPTH or signs > MAX_PRESET_DEPTH:
                raise ValueError(f"'{name}' is nested too deeply to be a Procedural Legs preset")
    except (tokenize.TokenError, IndentationError) as error:
        raise ValueError(f"'{name}' is not a Procedural Legs preset ({error})") from error


def read_preset(filepath):
    """The ``DATA`` dict of a preset file, read without running the file; raises ValueError (and OSError)."""
    name = os.path.basename(filepath)
    if os.path.getsize(filepath) > MAX_PRESET_BYTES:
        raise ValueError(f"'{name}' is larger than {MAX_PRESET_BYTES // (1024 * 1024)} MB: not a Procedural Legs "
                         "preset")
    with open(filepath, encoding="utf-8") as file:
        text = file.read(MAX_PRESET_BYTES + 1)
    _check_nesting(text, name)
    try:
        tree = ast.parse(text, filename=filepath)
    except (RecursionError, MemoryError) as error:  # what the depth check cannot foresee
        raise ValueError(f"'{name}' is too complex to be a Procedural Legs preset") from error
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "DATA" for t in node.targets):
            try:
                data = ast.literal_eval(node.value)
            except (RecursionError, MemoryError) as error:
                raise ValueError(f"'{name}' is too complex to be a Procedural Legs preset") from error
            legs = data.get("legs") if isinstance(data, dict) else None
            # A hand-edited file of the wrong shape is refused here, not half-applied later.
            if not isinstance(legs, (list, tuple)) or not all(isinstance(leg, dict) for leg in legs):
                break
            if not isinstance(data.get("settings", {}), dict):
                break
            return data
    raise ValueError(f"'{os.path.basename(filepath)}' is not a Procedural Legs preset")


def preset_directory(create=False):
    return bpy.utils.user_resource("SCRIPTS", path=os.path.join("presets", PRESET_SUBDIR), create=create)


class PROCEDURAL_LEGS_MT_presets(bpy.types.Menu):
    bl_label = "Leg Presets"
    preset_subdir = PRESET_SUBDIR
    preset_operator = "procedural_legs.preset_load"
    preset_extensions = {".py"}
    draw = bpy.types.Menu.draw_preset


class PROCEDURAL_LEGS_OT_preset_add(AddPresetBase, bpy.types.Operator):
    """Save the leg setup as a preset, or remove the chosen preset"""

    bl_idname = "procedural_legs.preset_add"
    bl_label = "Add Leg Preset"
    preset_menu = "PROCEDURAL_LEGS_MT_presets"
    preset_subdir = PRESET_SUBDIR
    preset_values = []  # unused: add() writes the file

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "ARMATURE"

    def add(self, context, filepath):
        write_preset(filepath, settings_to_dict(context.object.procedural_legs))


class PROCEDURAL_LEGS_OT_preset_load(bpy.types.Operator):
    """Load a leg setup preset onto the active armature (legs by bone names)"""

    bl_idname = "procedural_legs.preset_load"
    bl_label = "Load Leg Preset"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    filepath: StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})
    menu_idname: StringProperty(options={"SKIP_SAVE", "HIDDEN"})

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "ARMATURE"

    def execute(self, context):
        try:
            data = read_preset(self.filepath)
        except (OSError, SyntaxError, ValueError) as error:
            self.report({"ERROR"}, f"Cannot read the preset: {error}")
            return {"CANCELLED"}
        obj = context.object
        settings = obj.procedural_legs
        settings.live_preview = False
        skipped = apply_dict(settings, data)
        label = bpy.path.display_name(os.path.basename(self.filepath), title_case=False)
        PROCEDURAL_LEGS_MT_presets.bl_label = label
        missing = [p.message for p in problems.find_problems(obj) if p.code == "MISSING_BONE"]
        message = f"Loaded {len(settings.legs)} legs from preset '{label}'"
        if skipped or missing:
            self.report({"WARNING"}, message + "; " + "; ".join((skipped + missing)[:4]))
        else:
            self.report({"INFO"}, message)
        return {"FINISHED"}


CLASSES = (PROCEDURAL_LEGS_MT_presets, PROCEDURAL_LEGS_OT_preset_add, PROCEDURAL_LEGS_OT_preset_load)

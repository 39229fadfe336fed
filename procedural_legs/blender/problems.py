"""What is wrong with a leg setup, found before anything fails: the panel's problems box lists it, and
the live preview and the bake refuse a leg with the same message (``leg_problems``).

Every message names its leg, so it reads the same in the panel, an operator report or a log.
"""

import contextlib
import math
from dataclasses import dataclass

import bpy
import numpy as np

from . import detect, props, rig
from .rig import RigError

# Codes, for scripts and tests; the message is what the user reads.
MISSING_BONE = "MISSING_BONE"  # a bone named by the setup is not in the armature (renamed or deleted)
BAD_CHAIN = "BAD_CHAIN"  # chain longer than the hierarchy, zero-length bone, no foot bone set
SHARED_BONE = "SHARED_BONE"  # two legs use the same bone
NOT_ATTACHED = "NOT_ATTACHED"  # the chain does not hang from the body bone
UNREACHABLE = "UNREACHABLE"  # the rest position is farther from the hip than the leg is long
NOT_FINITE = "NOT_FINITE"  # a setting is NaN, infinite or absurdly large (FloatProperty limits clamp inf to
# 3.4e38 and let NaN through)
DEGENERATE = "DEGENERATE"  # the object's or a bone's matrix is singular or not finite (a scale of 0...)
NON_UNIFORM = "NON_UNIFORM"  # the object's world matrix scales its axes unequally or shears them (walks in world units)
NO_CONTROL = "NO_CONTROL"  # Controls output: a leg has no target control, or a control is part of a leg
OVERRIDDEN = "OVERRIDDEN"  # Bone Rotations output: a constraint (the rig's own IK...) sets a leg bone's rotation
NO_ENVIRONMENT = "NO_ENVIRONMENT"  # no mesh for the feet to stand on
NO_LEGS = "NO_LEGS"
NOT_ARMATURE = "NOT_ARMATURE"

# Slack on the reach test: a leg exactly as long as the distance is fine.
_REACH_SLACK = 1e-4
# No setting of a walk is sensibly beyond this (metres, seconds, radians...): a larger value was typed by
# mistake or clamped from infinity (3.4e38), and walking with it would overflow.
LARGEST_SETTING = 1e6
# A matrix with an axis shorter than this, or whose axes are this close to a plane (its determinant over the
# product of its axes' lengths), cannot be inverted reliably; a tiny but uniform scale (a rig in millimetres) can.
_SHORTEST_AXIS = 1e-9
_FLATTEST = 1e-6
# The armature object's world matrix may scale its axes by factors this far apart (relative) at most: a leg bone
# turning under a scale of (1, 2, 1) changes its world length (the walk's legs are rigid in world units), while
# float32 rounding and a rotating parent's wobble stay near 1e-7.
_UNEVEN = 1e-4


@dataclass(frozen=True)
class Problem:
    """One thing wrong with the setup; ``leg_index`` None: the whole rig."""

    leg_index: int | None
    message: str
    code: str = ""


def _not_finite(group):
    """Names of the float settings of ``group`` that are NaN, infinite or beyond ``LARGEST_SETTING``."""
    bad = []
    for prop in group.bl_rna.properties:
        if prop.type != "FLOAT":
            continue
        value = getattr(group, prop.identifier)
        values = tuple(value) if getattr(prop, "is_array", False) else (value,)
        if not all(math.isfinite(v) and abs(v) <= LARGEST_SETTING for v in values):
            bad.append(prop.name or prop.identifier)
    return bad


def _not_finite_message(names):
    return f"{', '.join(names)} {'is' if len(names) == 1 else 'are'} not a number of sensible size " \
        f"(NaN, infinite or beyond {LARGEST_SETTING:g})"


def _degenerate(matrices):
    """Whether each 4x4 matrix of ``matrices`` (mathutils or nested sequences) is not finite or cannot be inverted:
    (N,) bool, all in one numpy pass (a few microseconds a matrix less than one by one; a walk checks some 60)."""
    m = np.array(matrices, dtype=np.float64).reshape(-1, 4, 4)
    bad = ~np.isfinite(m).all(axis=(1, 2))
    m[bad] = np.eye(4)  # (already bad: kept out of the norms and determinants)
    lengths = np.linalg.norm(m[:, :3, :3], axis=1)
    bad |= lengths.min(axis=1) < _SHORTEST_AXIS
    return bad | (np.abs(np.linalg.det(m[:, :3, :3])) < _FLATTEST * np.prod(lengths, axis=1))


def matrix_problems(obj):
    """Problems of the matrices the walk inverts: the armature object's world matrix (a scale of 0 on any
    axis, its own or a parent's), the rest and pose matrices of the body bone, its parents and every leg
    bone. Cheap (no scene scan): the live preview checks them whenever it builds a walk."""
    # The basis too: it follows the channels at once, the world matrix only after the next evaluation.
    if _degenerate([obj.matrix_basis, obj.matrix_world]).any():
        scale = ", ".join(f"{v:g}" for v in obj.scale)
        return [Problem(None, f"Object '{obj.name}' has a zero or broken scale (its scale is ({scale}), or a "
                        "parent's is): the legs cannot be posed", DEGENERATE)]
    axes = np.array(obj.matrix_world, dtype=np.float64)[:3, :3]
    gram = axes.T @ axes  # s^2 I for a uniform scale with any rotation or mirror
    square = np.trace(gram) / 3.0
    if np.abs(gram - square * np.eye(3)).max() > 2.0 * _UNEVEN * square:
        scale = ", ".join(f"{v:g}" for v in obj.matrix_world.to_scale())
        return [Problem(None, f"Object '{obj.name}' has a non-uniform scale ({scale}; its own or a parent's): its "
                        "legs would change length as they turn; apply the scale (Ctrl A > Scale) or scale every "
                        "axis alike", NON_UNIFORM)]
    settings = obj.procedural_legs
    bones, pose_bones = obj.data.bones, obj.pose.bones if obj.pose is not None else None
    names = []
    body = rig.body_bone_name(obj)
    if body is not None:
        names += [body] + [b.name for b in bones[body].parent_recursive]
    for leg in settings.legs:
        try:
            names += rig.chain_bone_names(obj, leg.tip_bone, leg.chain_length)
        except RigError:
            continue  # the leg's own problem says why
    checked, rows = [], []  # (bone name, its pose bone or None); its rest (and pose) matrices
    for name in dict.fromkeys(names):
        bone = bones.get(name)
        pose_bone = pose_bones.get(name) if pose_bones is not None else None
        if bone is None:
            continue
        checked.append((name, pose_bone))
        # The rest matrix stands in for a missing pose bone's: only its own verdict counts then.
        rows.append((bone.matrix_local, *((pose_bone.matrix_basis, pose_bone.matrix) if pose_bone is not None
                                          else (bone.matrix_local, bone.matrix_local))))
    if rows:
        bad = _degenerate(rows).reshape(len(rows), 3).any(axis=1)
        if bad.any():
            name, pose_bone = checked[int(np.argmax(bad))]
            scale = ", ".join(f"{v:g}" for v in pose_bone.scale) if pose_bone is not None else "?"
            return [Problem(None, f"Bone '{name}' has a zero or broken scale (its scale is ({scale}), or a parent "
                            "bone's is): the legs cannot be posed", DEGENERATE)]
    return []


def value_problems(obj):
    """The rig-wide problems of values the walk cannot be computed with (``NOT_FINITE`` settings,
    ``DEGENERATE`` matrices, a ``NON_UNIFORM`` object scale): the live preview refuses the rig with these, as the
    bake does."""
    found = []
    bad = _not_finite(obj.procedural_legs)
    if bad:
        found.append(Problem(None, _not_finite_message(bad), NOT_FINITE))
    return found + matrix_problems(obj)


def _is_surface(obj):
    try:
        from . import ground

        return ground.is_surface(obj)
    except (ImportError, AttributeError):
        return obj.type == "MESH"


def _has_faces(objects):
    try:
        from . import ground
    except ImportError:
        return True
    return ground.has_faces(objects, bpy.context.evaluated_depsgraph_get())


def _belongs_to(obj, rig_names):
    try:
        from . import ground

        return ground.belongs_to_rig(obj, rig_names)
    except (ImportError, AttributeError):
        parent = obj
        while parent is not None:
            if parent.name in rig_names:
                return True
            parent = parent.parent
        return False


def environment_objects(obj, view_layer=None):
    """Objects the feet of ``obj`` may stand on: the meshes of ``settings.environment``, or (when it is
    empty) every visible mesh of the view layer that is not part of a walking rig."""
    settings = obj.procedural_legs
    rig_names = {obj.name}
    if settings.environment is not None:
        candidates = list(settings.environment.all_objects)
    else:
        # scene.objects: a view layer's object list lags behind until the next update.
        view_layer = view_layer or bpy.context.view_layer
        objects = bpy.context.scene.objects
        candidates = [o for o in objects if o.visible_get(view_layer=view_layer)]
        rig_names |= {o.name for o in objects if o.type == "ARMATURE" and len(o.procedural_legs.legs)}
    return [o for o in candidates if _is_surface(o) and not _belongs_to(o, rig_names)]


def _ancestors(bone):
    bone = bone.parent
    while bone is not None:
        yield bone.name
        bone = bone.parent


def _leg_problems(obj, index, leg, body, used):
    name = leg.name or leg.tip_bone or f"#{index + 1}"
    found = []
    bad = _not_finite(leg)
    if bad:
        found.append(Problem(index, f"Leg '{name}': {_not_finite_message(bad)}", NOT_FINITE))
    bones = obj.data.bones
    remembered = [n for n in leg.chain_bones.split(props.CHAIN_SEPARATOR) if n]
    gone = [n for n in remembered if n not in bones]
    if gone:
        found.append(Problem(index, f"Leg '{name}': bone '{gone[0]}' is missing (renamed or deleted?)", MISSING_BONE))
        return found
    if not leg.tip_bone:
        found.append(Problem(index, f"Leg '{name}' has no foot bone", BAD_CHAIN))
        return found
    if leg.tip_bone not in bones:
        found.append(Problem(index, f"Leg '{name}': bone '{leg.tip_bone}' is missing (renamed or deleted?)",
                             MISSING_BONE))
        return found
    try:
        chain = rig.read_chain(obj, leg.tip_bone, leg.chain_length)
    except RigError as error:
        found.append(Problem(index, f"Leg '{name}': {error}", BAD_CHAIN))
        return found
    if leg.foot_bones:
        try:
            detect.foot_rest(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
        except RigError as error:
            found.append(Problem(index, f"Leg '{name}': {error}", BAD_CHAIN))
            return found
    if remembered and list(chain.bones) != remembered:
        found.append(Problem(index, f"Leg '{name}': its chain is now {', '.join(chain.bones)}, not "
                             f"{', '.join(remembered)} as set up (bones reparented?)", BAD_CHAIN))
    for bone in chain.bones:
        if bone in used:
            found.append(Problem(index, f"Leg '{name}': bone '{bone}' also belongs to leg '{used[bone]}'",
                                 SHARED_BONE))
            break
    for bone in chain.bones:
        used.setdefault(bone, name)
    if body is not None:
        if body in chain.bones:
            found.append(Problem(index, f"Leg '{name}': the body bone '{body}' is part of the leg", NOT_ATTACHED))
        elif body not in _ancestors(bones[chain.bones[0]]):
            found.append(Problem(index, f"Leg '{name}': chain is not attached to the body bone '{body}'",
                                 NOT_ATTACHED))
    if obj.procedural_legs.output_mode == "CONTROLS":
        found += _control_problems(obj, index, name, leg)
    else:
        overridden = rig.overriding_constraint(obj, [n for part in detect.foot_split(
            obj, leg.tip_bone, leg.chain_length, leg.foot_bones) for n in part])
        if overridden:
            bone, constraint = overridden
            what = "the rig's IK" if constraint.type == "IK" else f"its {constraint.type.replace('_', ' ').title()}"
            found.append(Problem(index, f"Leg '{name}': {what} constraint '{constraint.name}' sets the rotation of "
                                 f"bone '{bone}', so the walk's bone rotations never show: use Rig Controls output "
                                 "(Walk panel) to walk through the rig's controls, or mute the constraint",
                                 OVERRIDDEN))
    length = float(chain.lengths.sum())
    distance = float(np.linalg.norm(np.array(leg.rest_position) - chain.joints[0]))
    if math.isfinite(distance) and distance > length * (1.0 + _REACH_SLACK) + 1e-9:
        found.append(Problem(
            index, f"Leg '{name}': rest position is {distance:.3g} m from the hip, farther than the leg's "
            f"length {length:.3g} m (the foot can never reach it)", UNREACHABLE))
    return found


def _control_problems(obj, index, name, leg):
    """Controls output: the leg's target control (needed) and pole control (optional) exist and are not bones of
    a leg's chain or foot (the rig's constraints pose those from the controls)."""
    bones = obj.data.bones
    if not leg.target_control:
        return [Problem(index, f"Leg '{name}' has no target control: Controls output moves the rig's IK foot "
                        "control (Detect Legs finds it; or pick it, or use Bone Rotations output)", NO_CONTROL)]
    found = []
    leg_bones = set()
    for other in obj.procedural_legs.legs:
        with contextlib.suppress(RigError, KeyError):  # a leg with a missing bone has its own problem
            leg_bones.update(part for split in detect.foot_split(obj, other.tip_bone, other.chain_length,
                                                                 other.foot_bones) for part in split)
    for label, control in (("target", leg.target_control), ("pole", leg.pole_control)):
        if not control:
            continue
        if control not in bones:
            found.append(Problem(index, f"Leg '{name}': {label} control '{control}' is missing (renamed or "
                                 "deleted?)", MISSING_BONE))
        elif control in leg_bones:
            found.append(Problem(index, f"Leg '{name}': {label} control '{control}' is a bone of a leg: pick the "
                                 "control the rig's IK constraint aims at", NO_CONTROL))
    return found


def find_problems(obj, view_layer=None):
    """Everything wrong with the leg setup of armature ``obj``: a list of Problem, rig-wide first."""
    if obj is None or obj.type != "ARMATURE":
        return [Problem(None, "Not an armature", NOT_ARMATURE)]
    settings = obj.procedural_legs
    found = value_problems(obj)
    label, named = rig.body_setting(obj)
    if named and named not in obj.data.bones:
        found.append(Problem(None, f"{label} '{named}' is missing (renamed or deleted?)", MISSING_BONE))
    if not settings.legs:
        found.append(Problem(None, "No legs yet: detect them or add them from selected bones", NO_LEGS))
    else:
        objects = environment_objects(obj, view_layer)
        where = (f"Collection '{settings.environment.name}' has" if settings.environment is not None
                 else "The scene has")
        if not objects:
            found.append(Problem(None, f"{where} no visible mesh for the feet to stand on", NO_ENVIRONMENT))
        elif not _has_faces(objects):
            found.append(Problem(None, f"{where} no faces for the feet to stand on (its curves or texts have no "
                                 "Extrude, Bevel or Fill, its meshes no faces)", NO_ENVIRONMENT))
    body = rig.body_bone_name(obj)
    used = {}
    for index, leg in enumerate(settings.legs):
        found += _leg_problems(obj, index, leg, body, used)
    return found


def leg_problems(obj, index):
    """Problems of leg ``index`` alone (the preview and the bake refuse the leg with these messages)."""
    return [p for p in find_problems(obj) if p.leg_index == index]


def rig_problems(obj):
    """Problems of the whole rig (leg_index None)."""
    return [p for p in find_problems(obj) if p.leg_index is None]

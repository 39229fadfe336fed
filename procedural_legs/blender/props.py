"""Settings stored on the armature object: ``obj.procedural_legs``.

Names here are a public contract (scripts and presets use them); change them only with a migration.
"""

import math

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

# What a settings change does to the live preview, which owns the cached walks (``listen``): the preview sits
# above these settings and registers its callbacks here when imported, so the settings never import it.
_listeners = {"changed": None, "live_preview_toggled": None, "puppet_toggled": None}


def listen(**callbacks):
    """``changed(obj)`` runs on any edit of a setting of armature ``obj`` (cached walks are stale);
    ``live_preview_toggled(obj, context)`` when its live preview is switched on or off; ``puppet_toggled(obj,
    context)`` when its puppet mode is (``blender/puppet.py``). Each module passes the callbacks it owns."""
    unknown = callbacks.keys() - _listeners.keys()
    if unknown:
        raise TypeError(f"props.listen: no such callback {sorted(unknown)}")
    _listeners.update(callbacks)


def _settings_changed(self, context):
    changed = _listeners["changed"]
    if changed is not None:
        changed(self.id_data)


def _gait_changed(self, context):
    # an animal gait comes with its textbook duty factor (the user may change it afterwards)
    from ..core import gait

    duty = gait.ANIMAL_DUTY.get(self.gait)
    if duty is not None and abs(self.duty_factor - duty) > 1e-6:
        self.duty_factor = duty
    _settings_changed(self, context)


CHAIN_SEPARATOR = "\n"


def _chain_changed(self, context):
    # Remember the chain's bone names: after a bone is renamed or deleted the problems box can name it.
    from . import rig

    try:
        self.chain_bones = CHAIN_SEPARATOR.join(rig.chain_bone_names(self.id_data, self.tip_bone, self.chain_length))
    except rig.RigError:
        pass  # keep the last chain that was whole
    _settings_changed(self, context)


def _toggled(kind):
    def update(self, context):
        toggled = _listeners[kind]
        if toggled is not None:
            toggled(self.id_data, context)

    return update


_live_preview_toggled = _toggled("live_preview_toggled")
_puppet_toggled = _toggled("puppet_toggled")


GAIT_ITEMS = (
    ("ADAPTIVE", "Adaptive", "Step whichever leg is furthest behind when the legs fall behind the body (trend rule)"),
    ("TRIPOD", "Tripod", "Alternating triangles of three legs: fast insect gait"),
    ("RIPPLE", "Ripple", "Legs on each side step in overlapping waves, the two sides half a cycle apart"),
    ("WAVE", "Wave", "One leg at a time from back to front: slow, very stable"),
    ("CUSTOM", "Custom", "Each leg steps at its own phase offset"),
    ("WALK", "Walk (4 legs)", "Lateral-sequence walk: left hind, left fore, right hind, right fore, a quarter "
     "cycle apart; three feet down"),
    ("TROT", "Trot (4 legs)", "Diagonal pairs step together (left fore with right hind), half a cycle apart"),
    ("PACE", "Pace (4 legs)", "Lateral pairs step together (left fore with left hind), half a cycle apart"),
    ("GALLOP", "Gallop (4 legs)", "Rotary gallop: left hind, right hind, then right fore, left fore; the pairs "
     "half a cycle apart"),
    ("BIPED_WALK", "Walk (2 legs)", "The two feet half a cycle apart, both down for a moment at each step"),
)

SWING_CURVE_ITEMS = (
    ("SMOOTH", "Smooth", "Ease in and out: the foot lifts and sets down gently"),
    ("LINEAR", "Linear", "Constant speed along the arc"),
    ("SHARP", "Sharp", "Quick lift, slow set-down: a deliberate, mechanical step"),
)

LIMIT_ITEMS = (
    ("NONE", "None", "Joints bend freely"),
    ("HINGE", "Hinge", "Interior joints bend about one axis within an angle range, like robot knees"),
    ("CONE", "Cone", "Interior joints swing at most a given angle from the parent bone"),
)

SIDE_ITEMS = (
    ("LEFT", "Left", "Leg on the creature's left side"),
    ("RIGHT", "Right", "Leg on the creature's right side"),
    ("CENTER", "Center", "Leg on the middle line, or not mirrored"),
)


class PROCEDURAL_LEGS_PG_leg(bpy.types.PropertyGroup):
    """One leg: a bone chain counted up from its foot tip."""

    name: StringProperty(name="Name", description="Name shown in the leg list", update=_settings_changed)
    enabled: BoolProperty(
        name="Enabled", default=True, description="Walk with this leg; disabled legs keep their pose",
        update=_settings_changed,
    )
    tip_bone: StringProperty(
        name="Foot Bone", description="The last bone of the leg (the foot or toe tip)", update=_chain_changed
    )
    chain_length: IntProperty(
        name="Chain Length", default=3, min=2, max=8,
        description="Number of bones in the leg, counted up from the foot bone (foot bone included)",
        update=_chain_changed,
    )
    chain_bones: StringProperty(
        name="Chain Bones",
        description="Names of the leg's bones (root first, one per line) when it was last whole: bookkeeping "
        "that lets the problems box name a renamed or deleted bone",
    )
    rest_position: FloatVectorProperty(
        name="Rest Position", size=3, subtype="TRANSLATION", unit="LENGTH",
        description="Where the foot rests, in the body's space; captured from the rest pose when the leg is added",
        update=_settings_changed,
    )
    reach: FloatProperty(
        name="Reach", default=0.3, min=0.001, soft_max=5.0, unit="LENGTH",
        description="How far the foot may stray from its rest position before it must step (radius)",
        update=_settings_changed,
    )
    step_height: FloatProperty(
        name="Step Height", default=0.1, min=0.0, soft_max=2.0, unit="LENGTH",
        description="Height of the foot's arc above the straight line from lift-off to landing",
        update=_settings_changed,
    )
    step_duration: FloatProperty(
        name="Step Duration", default=0.25, min=0.01, soft_max=5.0, unit="TIME_ABSOLUTE",
        description="Seconds a foot spends in the air during one step", update=_settings_changed,
    )
    swing_curve: EnumProperty(
        name="Swing Curve", items=SWING_CURVE_ITEMS, default="SMOOTH",
        description="Timing of the foot along its arc", update=_settings_changed,
    )
    upward_bias: FloatProperty(
        name="Upward Bias", default=0.05, min=0.0, soft_max=1.0, unit="LENGTH",
        description="Distance the joints are lifted before each solve so knees bend upward every frame "
        "(more = stiffer, higher knees)",
        update=_settings_changed,
    )
    use_pole: BoolProperty(
        name="Use Pole", default=False, description="Turn the knees toward a pole point", update=_settings_changed
    )
    pole_position: FloatVectorProperty(
        name="Pole", size=3, subtype="TRANSLATION", unit="LENGTH",
        description="Point in the body's space the knees turn toward", update=_settings_changed,
    )
    limit_mode: EnumProperty(
        name="Joint Limits", items=LIMIT_ITEMS, default="NONE",
        description="Optional limit on how the leg's interior joints bend", update=_settings_changed,
    )
    limit_min_angle: FloatProperty(
        name="Min Bend", default=0.0, min=-math.pi, max=math.pi, subtype="ANGLE",
        description="Smallest bend angle of a hinge joint", update=_settings_changed,
    )
    limit_max_angle: FloatProperty(
        name="Max Bend", default=math.radians(150.0), min=-math.pi, max=math.pi, subtype="ANGLE",
        description="Largest bend angle of a hinge joint", update=_settings_changed,
    )
    limit_cone_angle: FloatProperty(
        name="Cone Angle", default=math.radians(120.0), min=0.0, max=math.pi, subtype="ANGLE",
        description="Largest angle a joint may swing away from its parent bone's direction",
        update=_settings_changed,
    )
    phase_offset: FloatProperty(
        name="Phase Offset", default=0.0, min=0.0, max=1.0, subtype="FACTOR",
        description="Where in the gait cycle this leg lifts (Custom gait)", update=_settings_changed,
    )
    side: EnumProperty(
        name="Side", items=SIDE_ITEMS, default="CENTER", update=_settings_changed,
        description="Which side of the body the leg is on (set by Detect Legs from the name or position)",
    )
    group: IntProperty(
        name="Pair", default=0, min=0, description="Legs with the same pair number are mirror partners",
        update=_settings_changed,
    )
    foot_bones: IntProperty(
        name="Foot Bones", default=0, min=0, max=3,
        description="How many bones at the end of the leg form its foot below the ankle (foot and toe, paw, "
        "pastern and hoof), counted up from the lowest bone on the line through the foot bone and the bones "
        "attached to its tail; 0: no foot, the foot bone's tail touches the ground (insects, robots). The chain "
        "above the foot is solved to the ankle; the foot keeps its rest shape, laid on the ground. Set by Detect Legs",
        update=_settings_changed,
    )
    target_control: StringProperty(
        name="Target Control",
        description="The rig's own IK control for this foot (Rigify's foot_ik.L, an IK constraint's target), "
        "found by Detect Legs. In Controls output mode the walk moves it where the foot goes (keeping its rest "
        "offset to the foot) and the rig's constraints pose the leg",
        update=_settings_changed,
    )
    pole_control: StringProperty(
        name="Pole Control",
        description="The rig's own IK pole control for this leg, found by Detect Legs (optional). In Controls "
        "output mode the walk places it along the knee's bend direction, at its rest distance from the knee, when an "
        "IK constraint of the rig uses it as its pole (Rigify's while its Pole Vector switch is on)",
        update=_settings_changed,
    )


OUTPUT_MODE_ITEMS = (
    ("BONES", "Bone Rotations", "The walk writes the rotation of every leg bone (rigs without IK controls)"),
    ("CONTROLS", "Rig Controls", "The walk moves each leg's target control (and pole control) and the body "
     "control; the rig's own constraints pose the legs (Rigify-generated rigs, game rigs with IK constraints). "
     "The bake keys the controls"),
)


# The armature axes a rig may stand on (its Up Axis), named as Blender's exporters name their axes.
UP_AXES = ("Z", "Y", "X", "-Z", "-Y", "-X")


class PROCEDURAL_LEGS_PG_settings(bpy.types.PropertyGroup):
    """Everything the walk needs, stored on the armature object."""

    legs: CollectionProperty(type=PROCEDURAL_LEGS_PG_leg, name="Legs")
    active_leg_index: IntProperty(name="Active Leg", default=0, min=0, description="The leg shown and edited below")

    body_bone: StringProperty(
        name="Body Bone",
        description="Bone that carries the legs; empty: the common ancestor of the leg roots, else the object",
        update=_settings_changed,
    )
    up_axis: EnumProperty(
        name="Up Axis", default="Z", update=_settings_changed,
        items=[(axis, axis, f"The armature's {axis} axis points up when the rig stands on its feet")
               for axis in UP_AXES],
        description="The armature's axis that points up when the rig stands on its feet: the walk's body space and "
        "heights are measured along it. Set when the first leg is added (Detect Legs, Add Leg) from how the rig "
        "stands then: Y for an armature imported Y-up under a 90 degree turn (FBX), Z for most rigs",
    )
    output_mode: EnumProperty(
        name="Output", items=OUTPUT_MODE_ITEMS, default="BONES", update=_settings_changed,
        description="What the walk writes: the leg bones' rotations, or the rig's own IK controls (set by Detect "
        "Legs on a rig whose legs have IK controls)",
    )
    body_control: StringProperty(
        name="Body Control",
        description="Controls output: the rig's control that carries the body and gets its height and tilt "
        "(Rigify's torso, set by Detect Legs); empty: the Body Bone rule",
        update=_settings_changed,
    )
    body_height_weight: FloatProperty(
        name="Body Height", default=1.0, min=0.0, max=1.0, subtype="FACTOR",
        description="How much the body follows the height of the planted feet (0: exactly as animated)",
        update=_settings_changed,
    )
    body_tilt_weight: FloatProperty(
        name="Body Tilt", default=1.0, min=0.0, max=1.0, subtype="FACTOR",
        description="How much the body tilts with the ground under the feet (0: exactly as animated)",
        update=_settings_changed,
    )
    body_smoothing: FloatProperty(
        name="Smoothing", default=0.15, min=0.0, soft_max=2.0, unit="TIME_ABSOLUTE",
        description="Time constant of the body's height and tilt changes, in seconds (0: no smoothing)",
        update=_settings_changed,
    )
    spine_bend: BoolProperty(
        name="Bend Spine", default=True,
        description="When the legs hang from different bones of a spine (fore legs on the chest, hind legs on the "
        "pelvis), the spine bones between them pitch so each group of legs carries its own part of the body at its "
        "feet's height (in Controls output through the rig's spine controls). Off: the body tilts as one rigid piece",
        update=_settings_changed,
    )

    environment: PointerProperty(
        type=bpy.types.Collection, name="Environment",
        description="Collection whose meshes the feet may stand on; empty: every visible mesh outside the rig",
        update=_settings_changed,
    )
    max_ray_distance: FloatProperty(
        name="Ray Distance", default=5.0, min=0.01, soft_max=100.0, unit="LENGTH",
        description="How far above and below a foothold the ground is searched", update=_settings_changed,
    )
    slope_limit: FloatProperty(
        name="Slope Limit", default=math.radians(50.0), min=0.0, max=math.radians(180.0), subtype="ANGLE",
        description="Steepest surface a foot may stand on, against the world's up (Ground) or the body's (Climb: "
        "above 90 degrees to step from the floor onto a wall)", update=_settings_changed,
    )
    surface_mode: EnumProperty(
        name="Surface", default="GROUND", update=_settings_changed,
        items=[("GROUND", "Ground", "Gravity along the world's -Z: rays straight down, the body's height and tilt on "
                "top of its animation"),
               ("CLIMB", "Climb", "Any surface the legs reach (walls, ceilings): the body's up and height follow "
                "the surface under its feet, its animation is its motion on that surface")],
        description="What is up for this rig: the world's (Ground) or the surface's under its feet (Climb)",
    )
    align_feet: BoolProperty(
        name="Align Feet", default=False, description="Turn each foot bone to the surface it stands on",
        update=_settings_changed,
    )

    gait: EnumProperty(
        name="Gait", items=GAIT_ITEMS, default="ADAPTIVE", update=_gait_changed,
        description="How the legs take turns stepping (the adaptive rule of a four-legged animal trots at speed: "
        "from a Froude number of 0.5, faster for longer legs, or earlier where its legs cannot walk that fast)",
    )
    duty_factor: FloatProperty(
        name="Duty Factor", default=0.6, min=0.5, max=0.95, subtype="FACTOR",
        description="Share of each gait cycle a foot spends on the ground (phase gaits)", update=_settings_changed,
    )
    stride: FloatProperty(
        name="Stride", default=0.4, min=0.01, soft_max=5.0, unit="LENGTH",
        description="Distance the body travels per gait cycle (phase gaits); faster walking steps more often",
        update=_settings_changed,
    )
    max_airborne: IntProperty(
        name="Max Legs Up", default=3, min=1, soft_max=32,
        description="Most legs in the air at once (adaptive gait)", update=_settings_changed,
    )
    respect_neighbours: BoolProperty(
        name="Wait for Neighbours", default=True,
        description="Never lift a leg while a neighbouring leg is in the air (adaptive gait)",
        update=_settings_changed,
    )

    live_preview: BoolProperty(
        name="Live Preview", default=False,
        description="Walk the legs in the viewport whenever the frame changes", update=_live_preview_toggled,
    )
    puppet: BoolProperty(
        name="Puppet", default=False,
        description="With Live Preview on and the timeline stopped, the legs step in real time while you move the "
        "body (G, R, dragging a control), to block out a walk by hand. Wall-clock time, not frames: not "
        "deterministic, and never what playback, scrubbing or a bake show. Switching it off poses the walk of "
        "the current frame again; it switches itself off when a file is loaded",
        update=_puppet_toggled,
    )
    preview_walk: BoolProperty(
        name="Preview Walk", default=False,
        description="Move the body at the preview velocity from the start frame (for rigs without animation)",
        update=_settings_changed,
    )
    preview_velocity: FloatVectorProperty(
        name="Velocity", size=3, subtype="VELOCITY", unit="VELOCITY", default=(0.0, 0.5, 0.0),
        description="Preview walk speed in the body's space, metres per second", update=_settings_changed,
    )
    preview_turn_rate: FloatProperty(
        name="Turn Rate", default=0.0, soft_min=-math.tau, soft_max=math.tau, subtype="ANGLE",
        description="Preview walk turning speed about the body's up axis, per second", update=_settings_changed,
    )

    show_rest: BoolProperty(name="Rest Positions", default=True, description="Draw each foot's rest position")
    show_reach: BoolProperty(name="Reach", default=True, description="Draw each foot's reach circle")
    show_footholds: BoolProperty(name="Footholds", default=True, description="Draw planned footholds")
    show_trend: BoolProperty(name="Trend", default=False, description="Draw the adaptive gait's trend vector")
    show_support: BoolProperty(
        name="Support Polygon", default=False, description="Draw the polygon of the planted feet"
    )

    # Bake bookkeeping (blender/bake.py). The pointers are users: the action the rig had before its
    # bake is never orphaned (it survives save and reload) and restore_action can put it back.
    bake_previous_action: PointerProperty(
        type=bpy.types.Action, name="Action Before Bake",
        description="The action the armature played before its walk was baked (kept for Restore)",
    )
    bake_previous_slot: StringProperty(
        name="Slot Before Bake", description="Identifier of the action slot the armature used before the bake"
    )
    bake_action: PointerProperty(type=bpy.types.Action, name="Baked Action", description="The last baked walk")
    bake_nla_track: StringProperty(name="Bake NLA Track", description="NLA track holding the last bake, if any")
    bake_static_values: StringProperty(
        name="Pose Before Bake", options={"HIDDEN"},
        description="JSON of the un-animated channels the bake keys, as the user had them (put back on Restore)",
    )


CLASSES = (PROCEDURAL_LEGS_PG_leg, PROCEDURAL_LEGS_PG_settings)


def register_extra():
    bpy.types.Object.procedural_legs = PointerProperty(type=PROCEDURAL_LEGS_PG_settings)


def unregister_extra():
    del bpy.types.Object.procedural_legs

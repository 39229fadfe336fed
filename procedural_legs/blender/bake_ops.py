"""The bake's operators and panel: ``procedural_legs.bake`` (a modal BakeJob with progress and cancel),
``procedural_legs.restore_action`` and the Bake panel (the work itself is in ``bake``)."""

import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from .bake import BakeError, BakeJob, baked_target, check_bakeable, clear_range, playing_bake, restore_previous_action
from .bake_keys import DEFAULT_TOLERANCE


def _armature(context):
    obj = context.object
    return obj if obj is not None and obj.type == "ARMATURE" else None


def _baked_armature(operator, context):
    """The active armature when it has a bake (an operator's poll: else None and the operator's poll message)."""
    obj = _armature(context)
    if obj is None or obj.procedural_legs.bake_action is None:
        operator.poll_message_set("Bake the walk first")
        return None
    return obj


KEY_MODE_ITEMS = (
    ("EVERY", "Every Frame", "A key on every frame: plays back exactly as the preview"),
    ("STEP", "Every N Frames", "A key every N frames (and on the last frame)"),
    ("REDUCE", "Reduced", "As few keys as keep every foot within the tolerance of the preview (checked)"),
    ("SPARSE", "Sparse", "Bezier keys where the motion needs them (a step's lift, apex and landing, two per hold), "
               "every foot within the tolerance of the preview (checked)"),
)
INTERPOLATION_ITEMS = (
    ("LINEAR", "Linear", "Straight lines between keys"),
    ("BEZIER", "Bezier", "Smooth curves between keys (auto-clamped handles)"),
)


class _FrameRange:
    """The frames an operator works on: Start..End, the scene's range where they are not set."""

    frame_start: IntProperty(name="Start", description="First frame (default: the scene's start)")
    frame_end: IntProperty(name="End", description="Last frame (default: the scene's end)")

    def _frames(self, context):
        scene = context.scene
        start = self.frame_start if self.properties.is_property_set("frame_start") else scene.frame_start
        end = self.frame_end if self.properties.is_property_set("frame_end") else scene.frame_end
        return start, end


class PROCEDURAL_LEGS_OT_bake(_FrameRange, bpy.types.Operator):
    """Bake the walk into a new action on the armature (the previous action is kept and can be restored)"""

    bl_idname = "procedural_legs.bake"
    bl_label = "Bake Walk"
    bl_options = {"REGISTER", "UNDO"}

    key_mode: EnumProperty(name="Keys", items=KEY_MODE_ITEMS, default="EVERY")
    step: IntProperty(name="Every", default=2, min=1, soft_max=100, description="Frames between keys (Every N)")
    tolerance: FloatProperty(
        name="Tolerance", default=DEFAULT_TOLERANCE, min=1e-6, soft_max=0.05, unit="LENGTH", precision=4,
        description="Largest distance a foot may be from the preview's with reduced or sparse keys",
    )
    interpolation: EnumProperty(name="Interpolation", items=INTERPOLATION_ITEMS, default="LINEAR")
    use_nla: BoolProperty(
        name="NLA Track", default=False,
        description="Put the bake on a new NLA track instead of making it the active action",
    )
    into_bake: BoolProperty(
        name="Into Baked Action", default=False,
        description="Bake only frames Start..End into the rig's existing baked action: its keys outside them are "
                    "kept exactly (never the user's own action)",
    )

    _job = None
    _steps = None
    _timer = None

    @classmethod
    def poll(cls, context):
        if _armature(context) is None:
            cls.poll_message_set("Select an armature")
            return False
        return True

    def _make_job(self, context):
        start, end = self._frames(context)
        return BakeJob(context.scene, _armature(context), start, end, mode=self.key_mode, step=self.step,
                       tolerance=self.tolerance, use_nla=self.use_nla, interpolation=self.interpolation,
                       into_bake=self.into_bake)

    def _finished(self, job):
        r = job.result
        if job.into_bake:
            self.report({"INFO"}, f"Baked frames {job.frame_start}-{job.frame_end} of '{job.obj_name}' into "
                                  f"'{r.action_name}': {r.keys} keys, the keys outside kept{r.slow_path_note}")
            return {"FINISHED"}
        where = f"NLA track '{r.nla_track}'" if r.nla_track else "the active action"
        checked = f", feet within {r.max_foot_error * 1000:.2f} mm" if r.verified else ""
        if r.attempts and not r.verified:
            self.report({"WARNING"}, f"Feet up to {r.max_foot_error * 1000:.2f} mm from the walk (the walk does not "
                                     "repeat exactly)")
        self.report({"INFO"}, f"Baked {r.frames} frames of '{job.obj_name}' into '{r.action_name}' ({where}): "
                              f"{r.keys} keys on {r.fcurves} curves{checked}{r.slow_path_note}")
        return {"FINISHED"}

    def execute(self, context):
        obj = _armature(context)
        try:
            check_bakeable(obj, 0, 0)
            job = self._make_job(context)
            if self.into_bake:
                baked_target(obj)
        except BakeError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        try:
            for fraction in job.steps():
                wm.progress_update(int(fraction * 1000))
        except BakeError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        except Exception as error:  # a bug or a fault in a dependency: rolled back, reported, not raised
            self.report({"ERROR"}, f"Bake failed, nothing was changed: {type(error).__name__}: {error}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        return self._finished(job)

    def invoke(self, context, event):
        # Interactive: run in steps from a timer so Esc can cancel a long bake.
        try:
            check_bakeable(_armature(context), 0, 0)
            self._job = self._make_job(context)
            if self.into_bake:
                baked_target(_armature(context))
        except BakeError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if bpy.app.background or context.window is None or len(self._job_frames()) < 200:
            return self.execute(context)
        self._steps = self._job.steps()
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.001, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _job_frames(self):
        return range(self._job.frame_start, self._job.frame_end + 1)

    def _stop(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()

    def modal(self, context, event):
        if event.type == "ESC":
            self._job.cancel()
            self._stop(context)
            self.report({"WARNING"}, "Bake cancelled: nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        deadline = time.perf_counter() + 0.1
        try:
            while time.perf_counter() < deadline:
                fraction = next(self._steps)
                context.window_manager.progress_update(int(fraction * 1000))
        except StopIteration:
            self._stop(context)
            return self._finished(self._job)
        except Exception as error:
            self._stop(context)
            self.report({"ERROR"}, str(error) if isinstance(error, BakeError) else f"Bake failed: {error}")
            return {"CANCELLED"}
        return {"RUNNING_MODAL"}


class PROCEDURAL_LEGS_OT_restore_action(bpy.types.Operator):
    """Put back the action the armature had before the last bake (the baked action is kept)"""

    bl_idname = "procedural_legs.restore_action"
    bl_label = "Restore Previous Action"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = _baked_armature(cls, context)
        if obj is None:
            return False
        if not playing_bake(obj):
            cls.poll_message_set("The armature is not playing its bake")
            return False
        return True

    def execute(self, context):
        obj = _armature(context)
        if obj.library is not None or not obj.is_editable:
            self.report({"ERROR"}, f"'{obj.name}' is linked from a library and cannot be changed")
            return {"CANCELLED"}
        try:
            name = restore_previous_action(obj)
        except BakeError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Restored action '{name}'" if name else "Removed the baked action from the rig")
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_clear_baked_range(_FrameRange, bpy.types.Operator):
    """Remove the keys of frames Start..End from the armature's baked action (the keys outside are kept exactly)"""

    bl_idname = "procedural_legs.clear_baked_range"
    bl_label = "Clear Baked Range"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _baked_armature(cls, context) is not None

    def execute(self, context):
        start, end = self._frames(context)
        obj = _armature(context)
        try:
            removed = clear_range(obj, start, end)
        except BakeError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Cleared frames {start}-{end} of '{obj.procedural_legs.bake_action.name}': "
                              f"{removed} keys removed, the keys outside kept")
        return {"FINISHED"}


class PROCEDURAL_LEGS_PT_bake(bpy.types.Panel):
    bl_label = "Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Legs"
    bl_parent_id = "PROCEDURAL_LEGS_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return _armature(context) is not None

    def draw(self, context):
        settings = context.object.procedural_legs
        column = self.layout.column(align=True)
        column.operator("procedural_legs.bake", icon="REC")
        column.operator("procedural_legs.restore_action", icon="LOOP_BACK")
        if settings.bake_action is not None:
            row = column.row(align=True)
            row.operator("procedural_legs.bake", text="Bake Range Into Bake", icon="REC").into_bake = True
            row.operator("procedural_legs.clear_baked_range", text="Clear Range", icon="X")
        if settings.bake_action is not None:
            column.label(text=f"Baked: {settings.bake_action.name}", icon="ACTION")


CLASSES = (PROCEDURAL_LEGS_OT_bake, PROCEDURAL_LEGS_OT_restore_action, PROCEDURAL_LEGS_OT_clear_baked_range,
           PROCEDURAL_LEGS_PT_bake)

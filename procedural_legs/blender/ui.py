"""Sidebar panels in the 3D viewport, tab "Legs", for the active armature."""

import bpy

from . import presets, problems

MAX_PROBLEMS_SHOWN = 12


class PROCEDURAL_LEGS_UL_legs(bpy.types.UIList):
    def draw_item(self, context, layout, data, leg, icon, active_data, active_property, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.prop(leg, "enabled", text="")
        row.prop(leg, "name", text="", emboss=False)
        obj = data.id_data
        if leg.tip_bone not in obj.data.bones:
            row.label(text="", icon="ERROR")
        row.label(text=f"{leg.chain_length} bones" + (f", foot {leg.foot_bones}" if leg.foot_bones else ""))


class _LegsPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Legs"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "ARMATURE"


class PROCEDURAL_LEGS_PT_main(_LegsPanel, bpy.types.Panel):
    bl_label = "Procedural Legs"

    def draw(self, context):
        layout = self.layout
        obj = context.object
        settings = obj.procedural_legs
        layout.prop(settings, "live_preview", toggle=True, icon="PLAY")
        row = layout.row(align=True)
        row.menu("PROCEDURAL_LEGS_MT_presets", text=presets.PROCEDURAL_LEGS_MT_presets.bl_label)
        row.operator("procedural_legs.preset_add", text="", icon="ADD")
        row.operator("procedural_legs.preset_add", text="", icon="REMOVE").remove_active = True
        row = layout.row()
        row.template_list("PROCEDURAL_LEGS_UL_legs", "", settings, "legs", settings, "active_leg_index", rows=4)
        column = row.column(align=True)
        column.operator("procedural_legs.add_leg", icon="ADD", text="")
        column.operator("procedural_legs.remove_leg", icon="REMOVE", text="")
        column.separator()
        column.operator("procedural_legs.move_leg", icon="TRIA_UP", text="").direction = "UP"
        column.operator("procedural_legs.move_leg", icon="TRIA_DOWN", text="").direction = "DOWN"
        row = layout.row(align=True)
        row.operator("procedural_legs.detect_legs", icon="VIEWZOOM")
        row.operator("procedural_legs.capture_rest", icon="POSE_HLT", text="Capture Rest")
        row = layout.row(align=True)
        row.operator("procedural_legs.copy_setup", icon="PASTEDOWN")
        row.operator("procedural_legs.reset", icon="TRASH")
        found = problems.find_problems(obj, context.view_layer)
        if found:
            box = layout.box()
            box.label(text=f"Problems ({len(found)})", icon="ERROR")
            column = box.column(align=True)
            for problem in found[:MAX_PROBLEMS_SHOWN]:
                column.label(text=problem.message, icon="DOT")
            if len(found) > MAX_PROBLEMS_SHOWN:
                column.label(text=f"... and {len(found) - MAX_PROBLEMS_SHOWN} more")


class PROCEDURAL_LEGS_PT_leg(_LegsPanel, bpy.types.Panel):
    bl_label = "Leg"
    bl_parent_id = "PROCEDURAL_LEGS_PT_main"

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        settings = context.object.procedural_legs
        return 0 <= settings.active_leg_index < len(settings.legs)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        obj = context.object
        leg = obj.procedural_legs.legs[obj.procedural_legs.active_leg_index]
        layout.prop_search(leg, "tip_bone", obj.data, "bones")
        for name in ("chain_length", "foot_bones", "rest_position", "reach", "step_height", "step_duration",
                     "swing_curve", "upward_bias", "side", "group", "phase_offset"):
            layout.prop(leg, name)
        if obj.procedural_legs.output_mode == "CONTROLS" or leg.target_control or leg.pole_control:
            layout.prop_search(leg, "target_control", obj.data, "bones")
            layout.prop_search(leg, "pole_control", obj.data, "bones")
        layout.prop(leg, "use_pole")
        if leg.use_pole:
            layout.prop(leg, "pole_position")
        layout.prop(leg, "limit_mode")
        if leg.limit_mode == "HINGE":
            layout.prop(leg, "limit_min_angle")
            layout.prop(leg, "limit_max_angle")
        elif leg.limit_mode == "CONE":
            layout.prop(leg, "limit_cone_angle")


class PROCEDURAL_LEGS_PT_walk(_LegsPanel, bpy.types.Panel):
    bl_label = "Walk"
    bl_parent_id = "PROCEDURAL_LEGS_PT_main"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        settings = context.object.procedural_legs
        layout.prop(settings, "gait")
        if settings.gait == "ADAPTIVE":
            layout.prop(settings, "max_airborne")
            layout.prop(settings, "respect_neighbours")
        else:
            layout.prop(settings, "duty_factor")
            layout.prop(settings, "stride")
        layout.prop(settings, "output_mode")
        if settings.output_mode == "CONTROLS":
            layout.prop_search(settings, "body_control", context.object.data, "bones")
        layout.prop_search(settings, "body_bone", context.object.data, "bones")
        layout.prop(settings, "up_axis")
        for name in ("body_height_weight", "body_tilt_weight", "body_smoothing", "spine_bend"):
            layout.prop(settings, name)
        layout.prop(settings, "environment")
        for name in ("surface_mode", "max_ray_distance", "slope_limit", "align_feet"):
            layout.prop(settings, name)


class PROCEDURAL_LEGS_PT_preview(_LegsPanel, bpy.types.Panel):
    bl_label = "Preview"
    bl_parent_id = "PROCEDURAL_LEGS_PT_main"

    def draw(self, context):
        from . import preview, puppet

        layout = self.layout
        layout.use_property_split = True
        settings = context.object.procedural_legs
        layout.prop(settings, "preview_walk")
        if settings.preview_walk:
            layout.prop(settings, "preview_velocity")
            layout.prop(settings, "preview_turn_rate")
        puppet.draw_toggle(layout, context)
        preview.draw_preview_section(layout, context)


class PROCEDURAL_LEGS_PT_overlay(_LegsPanel, bpy.types.Panel):
    bl_label = "Overlay"
    bl_parent_id = "PROCEDURAL_LEGS_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.object.procedural_legs
        column = self.layout.column(align=True)
        for name in ("show_rest", "show_reach", "show_footholds", "show_trend", "show_support"):
            column.prop(settings, name)


CLASSES = (
    PROCEDURAL_LEGS_UL_legs,
    PROCEDURAL_LEGS_PT_main,
    PROCEDURAL_LEGS_PT_leg,
    PROCEDURAL_LEGS_PT_walk,
    PROCEDURAL_LEGS_PT_preview,
    PROCEDURAL_LEGS_PT_overlay,
)

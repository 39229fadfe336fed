"""Live preview across undo/redo, save and reload, add-on disable/enable, and a Cycles render: each in a
fresh Blender process (undo works headless on 4.2 and 5.0; session_uid survives undo on both)."""

from blender_process import run_blender

SETUP = """
import bpy
import numpy as np
from procedural_legs.blender import creatures, ops, preview, scenery

bpy.ops.wm.read_homefile(use_empty=True)
scene = bpy.context.scene
scene.frame_start, scene.frame_end = 1, 40
scenery.mesh_from_arrays("Ground", np.array([(-20, -20, 0), (20, -20, 0), (20, 20, 0), (-20, 20, 0)]), [(0, 1, 2, 3)])
obj, legs = creatures.build_creature("HEXAPOD", "Hex")
for leg in legs:
    ops.add_leg(obj, leg.bones[-1], len(leg.bones))
obj.procedural_legs.preview_walk = True
# The user's own static pose on a few channels.
obj.pose.bones["body"].location = (0.0, 0.0, 0.02)
obj.pose.bones[legs[0].bones[1]].rotation_quaternion = (0.98, 0.2, 0.0, 0.0)

def channels(o=None):
    o = o or bpy.data.objects["Hex"]
    return [[pb.name, pb.rotation_mode, list(pb.location), list(pb.rotation_quaternion),
             list(pb.rotation_euler), list(pb.scale)] for pb in o.pose.bones]

def tips(o=None):
    o = o or bpy.data.objects["Hex"]
    bpy.context.view_layer.update()
    w = np.array(o.matrix_world)
    p = np.array([tuple(pb.tail) for pb in o.pose.bones])
    return (p @ w[:3, :3].T + w[:3, 3]).tolist()

USER = channels()
"""


def close(a, b, tol=1e-6):
    import numpy as np

    return float(np.abs(np.array(a) - np.array(b)).max()) <= tol


def test_undo_and_redo_drop_the_cache_and_show_the_right_walk():
    result = run_blender(SETUP + """
obj.procedural_legs.live_preview = True
for f in range(1, 21):
    scene.frame_set(f)
before = tips()
bpy.ops.ed.undo_push(message="walked")
obj.procedural_legs.legs[0].reach = 0.15
obj.procedural_legs.preview_velocity = (0.0, 0.8, 0.0)
bpy.ops.ed.undo_push(message="faster")
scene.frame_set(20)
changed = tips()
cached_before_undo = bool(preview.cached_rigs())
bpy.ops.ed.undo()
scene = bpy.context.scene  # undo replaced every datablock
obj = bpy.data.objects["Hex"]
cleared = not preview.cached_rigs()
scene.frame_set(20)
after_undo = tips()
speed_after_undo = tuple(obj.procedural_legs.preview_velocity)
bpy.ops.ed.redo()
scene = bpy.context.scene
cleared_redo = not preview.cached_rigs()
scene.frame_set(20)
after_redo = tips()
bpy.data.objects["Hex"].procedural_legs.live_preview = False
emit({"before": before, "changed": changed, "after_undo": after_undo, "after_redo": after_redo,
      "cached": cached_before_undo, "cleared": cleared, "cleared_redo": cleared_redo,
      "speed": speed_after_undo, "restored": channels() == USER})
""")
    assert result["cached"] and result["cleared"] and result["cleared_redo"]
    assert result["speed"] == [0.0, 0.5, 0.0] or tuple(result["speed"]) == (0.0, 0.5, 0.0)
    assert not close(result["before"], result["changed"], 1e-3)
    assert close(result["after_undo"], result["before"])
    assert close(result["after_redo"], result["changed"])
    assert result["restored"]


def test_save_and_reload_with_preview_on(tmp_path):
    path = str(tmp_path / "walk.blend")
    result = run_blender(SETUP + f"""
obj.procedural_legs.live_preview = True
for f in range(1, 16):
    scene.frame_set(f)
before = tips()
bpy.ops.wm.save_as_mainfile(filepath={path!r})
bpy.ops.wm.open_mainfile(filepath={path!r})
scene = bpy.context.scene
obj = bpy.data.objects["Hex"]
on_after_load = obj.procedural_legs.live_preview
cached_after_load = bool(preview.cached_rigs())
scene.frame_set(15)
after = tips()
scene.frame_set(3)
scene.frame_set(15)
again = tips()
obj.procedural_legs.live_preview = False
emit({{"before": before, "after": after, "again": again, "on": on_after_load, "cached": cached_after_load,
       "restored": channels() == USER}})
""")
    assert result["on"] and not result["cached"]
    assert close(result["after"], result["before"]) and close(result["again"], result["before"])
    assert result["restored"]  # the user's own pose, not the one the preview wrote before saving


def test_disable_and_enable_the_addon_with_preview_on():
    result = run_blender(SETUP + """
import procedural_legs
obj.procedural_legs.live_preview = True
for f in range(1, 13):
    scene.frame_set(f)
walked = tips()
procedural_legs.unregister()
restored_on_disable = channels() == USER
scene.frame_set(12)
still_user = channels() == USER
procedural_legs.register()
obj = bpy.data.objects["Hex"]
on_again = obj.procedural_legs.live_preview
scene.frame_set(12)
after = tips()
obj.procedural_legs.live_preview = False
emit({"walked": walked, "after": after, "restored": restored_on_disable, "still_user": still_user,
      "on": on_again, "final": channels() == USER})
""")
    assert result["restored"] and result["still_user"]
    assert result["on"]
    assert close(result["after"], result["walked"])
    assert result["final"]


def test_cycles_render_of_three_frames_shows_the_viewport_walk(tmp_path):
    out = str(tmp_path / "frame_")
    result = run_blender(SETUP + f"""
from procedural_legs.blender import preview as pv
scenery.robot_mesh(obj, legs)  # something to see: meshes parented to the bones
obj.procedural_legs.live_preview = True
viewport = {{}}
for f in (1, 2, 3):
    scene.frame_set(f)
    viewport[f] = tips()
scene.frame_set(10)  # the render starts elsewhere: it must reach frames 1-3 itself

seen = {{}}
modes = []

def record(scene, depsgraph=None):
    if depsgraph is None:
        return
    modes.append(depsgraph.mode)
    if depsgraph.mode != "RENDER":
        return
    # The original pose the preview wrote for this frame (the render depsgraph evaluates it after the
    # frame-change handlers; reading the render depsgraph's copy here would be too early).
    seen[scene.frame_current] = tips()

bpy.app.handlers.frame_change_post.append(record)  # after the preview's own handler
cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
scene.collection.objects.link(cam)
cam.location = (0.0, -2.0, 1.2)
cam.rotation_euler = (1.1, 0.0, 0.0)
scene.camera = cam
scenery.sun("Sun", scene=scene)
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 1
scene.render.resolution_x = scene.render.resolution_y = 32
scene.render.resolution_percentage = 100
scene.frame_start, scene.frame_end = 1, 3
scene.render.filepath = {out!r}
scene.render.image_settings.file_format = "PNG"
result = bpy.ops.render.render(animation=True)
import glob
files = sorted(glob.glob({out!r} + "*"))
bpy.app.handlers.frame_change_post.remove(record)

def pixels(path):
    image = bpy.data.images.load(path)
    values = np.array(image.pixels[:])
    bpy.data.images.remove(image)
    return values

# The same frame rendered as a still after going there in the viewport: the same picture.
scene.frame_set(1)
scene.render.filepath = {out!r} + "still.png"
bpy.ops.render.render(write_still=True)
same = float(np.abs(pixels(files[0]) - pixels({out!r} + "still.png")).max())
scene.frame_set(3)
bpy.ops.render.render(write_still=True)
other = float(np.abs(pixels(files[0]) - pixels({out!r} + "still.png")).max())
emit({{"result": sorted(result), "viewport": viewport, "seen": seen, "modes": sorted(set(modes)),
       "files": len(files), "status": pv.status(obj), "same": same, "other": other}})
""")
    assert result["result"] == ["FINISHED"] and result["files"] == 3
    assert result["status"] is None
    assert "RENDER" in result["modes"]
    assert sorted(result["seen"]) == ["1", "2", "3"]
    for f in ("1", "2", "3"):
        assert close(result["seen"][f], result["viewport"][f], 1e-5), f
    assert result["same"] == 0.0 and result["other"] > 0.0  # the picture shows the walk, frame by frame

"""Pure-numpy locomotion core: FABRIK, step planning, swing arcs, body pose, walker state, metrics.

Nothing here imports bpy or mathutils: the ground is a function passed in, so a whole walk can be
simulated, tested and benchmarked without Blender.
"""

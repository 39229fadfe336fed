"""Controls output (``output_mode`` CONTROLS): where the walk puts a rig's own IK controls, so that the rig's
constraints pose its legs (a Rigify-generated rig, a game rig with IK constraints).

Per leg, the *target control* (``leg.target_control``) keeps its rest offset to the foot: the foot as the walk
lays it on the ground (the ankle, the chain's end, turned by the foot's rotation from rest; a leg without foot
bones turns with the body), so ``control = T(ankle) @ turn @ T(-ankle at rest) @ control at rest`` in armature
space. The optional *pole control* goes along the knee's bend direction (the knee's offset from the line hip to
ankle), at its rest distance from the knee, turned as the foot is, when an IK constraint of the rig uses it as its
pole (``_used_poles``: Rigify's stays put while its Pole Vector switch is off). The body's height and tilt go on
the body control (``body_control``, the body owner: ``rig.body_bone_name``), as on the body bone in bone mode.

The legs do not stretch while the walk drives them: every bone with some IK Stretch in the chain of an IK
constraint (with Stretch on) that a leg's target control moves (its target follows the control) is given an IK
Stretch of 0 (``stretchy``, written by ``pose.apply``, given back when the preview stops, keyed by the bake) on
every frame the walk's leg is within the rig's own reach (``straight``: the shortest of those chains that run from
the leg's hip to its ankle), and the walk's legs never get straighter than SAFE_REACH of that reach
(``WalkerConfig.max_reach``, set by ``rig_config.RigSetup``: planted feet step or the body comes down, a swing's
arc is pulled in), so the rig never needs its stretch. Blender's IK solver otherwise uses that stretch even with the
target within reach: Rigify's legs (IK Stretch 0.1 on their MCH bones) scaled by up to 0.9 % as they bent away
from rest (by about 3 % of the change in the hip-to-target distance, shorter as well as longer), and a baked
walk's deform bones then held a shear that a glTF or FBX export cannot carry (feet 5.2 mm off in glTF; 0.98 mm
with the stretch off but where a leg was within 1 % of straight). Rigify's IK Stretch slider does not help: it
only keeps the target within 103.5 % of the leg's length. Nor is the reach of the chain to the ankle all: Rigify's
front paw turns its foot 80 % toward the knee of that chain (0.6664 m against the deform chain's 0.6698 m), and
the chain of thigh and shin aims at the wrist this puts 0.1325 m from the ankle, which passes the reach of thigh
and shin (0.5373 m) before the ankle chain is straight: with the foot level from 99.4-99.6 % of its reach, with the
foot laid on a slope earlier (the noise terrain: the rig's ankle 0.4 mm off its control at 98.5 %, 2.7 mm at 99 %;
within 0.05 mm at 98 %), hence SAFE_REACH's 2 %. Its front legs stand at 98.0 % at rest, at the cap, with no room
to stride: where a leg's rest stance is farther than CROUCH of its cap from its hip, the body rides lower by the
least that brings every leg within it (``rig_config._crouch``: 39.5 mm for the basic quadruped), its rest points and
feet raised that much toward the hips.

``ControlWriter`` holds the rest data (names, never bpy references); ``pose.apply`` turns its armature-space
matrices into the controls' channels.
"""

import numpy as np

from .pose_math import to_numpy

SAFE_REACH = 0.98  # share of the rig's own reach (``ControlWriter.straight``) the walk's legs are capped at
CROUCH = 0.94  # share of that cap a leg's rest stance stands within: the body rides lower where one stands farther


class ControlWriter:
    """Rest data of a rig's leg controls for the legs of a ``rig_config.RigSetup`` (its used legs, in order)."""

    def __init__(self, obj, setup):
        bones = obj.data.bones
        settings = obj.procedural_legs
        feet = setup.config.foot_bones
        used_poles = _used_poles(obj)
        self.targets, self.poles, self.feet = [], [], []
        self.ankle_index, self.knee_index = [], []
        self.target_offsets, self.pole_offsets, self.pole_distances, self.pole_directions = [], [], [], []
        for leg, (chain, index) in enumerate(zip(setup.chains, setup.leg_indices, strict=True)):
            count = int(feet[leg]) if feet is not None else 0
            names = chain[:len(chain) - count]  # hip to ankle
            joints = np.array([tuple(bones[n].head_local) for n in names] + [tuple(bones[names[-1]].tail_local)],
                              dtype=np.float64)
            ankle = joints[-1]
            settings_leg = settings.legs[index]
            target = settings_leg.target_control
            self.targets.append(target)
            self.feet.append(count > 0)
            self.ankle_index.append(len(names))
            rest = to_numpy(bones[target].matrix_local)
            rest[:3, 3] -= ankle  # the control's rest matrix seen from the ankle at rest
            self.target_offsets.append(rest)
            pole = settings_leg.pole_control if settings_leg.pole_control in used_poles else ""
            knee = _knee(joints) if pole else None
            if knee is None:
                pole = ""
            self.poles.append(pole)
            self.knee_index.append(knee)
            if pole:
                rest = to_numpy(bones[pole].matrix_local)
                offset = rest[:3, 3] - joints[knee]
                distance = float(np.linalg.norm(offset))
                self.pole_distances.append(distance)
                self.pole_directions.append(offset / distance if distance > 1e-12 else _bend(*joints[[0, knee, -1]]))
                self.pole_offsets.append(rest)
            else:
                self.pole_distances.append(0.0)
                self.pole_directions.append(None)
                self.pole_offsets.append(None)
        self.names = tuple(self.targets) + tuple(p for p in self.poles if p)
        self.stretch_bones = [names for names, _ in setup.ik_stretch]
        self.straight = [reach for _, reach in setup.ik_stretch]
        self.stretchy = tuple(dict.fromkeys(n for names in self.stretch_bones for n in names))
        self.parents = {name: (bones[name].parent.name if bones[name].parent is not None else None)
                        for name in self.names}

    def matrices(self, joints, turns):
        """{control: armature-space 4x4 matrix}. ``joints`` (L,J,3) the solved joints in armature space,
        ``turns`` (L,3,3) each foot's armature-space rotation from rest."""
        result = {}
        for leg, target in enumerate(self.targets):
            turn = np.eye(4)
            turn[:3, :3] = turns[leg]
            ankle = joints[leg, self.ankle_index[leg]]
            matrix = turn @ self.target_offsets[leg]
            matrix[:3, 3] += ankle
            result[target] = matrix
            pole = self.poles[leg]
            if pole:
                knee = joints[leg, self.knee_index[leg]]
                hip = joints[leg, 0]
                bend = _bend(hip, knee, ankle)
                if bend is None:  # a straight leg: the rest direction from the knee, turned with the foot
                    bend = turns[leg] @ self.pole_directions[leg]
                matrix = turn @ self.pole_offsets[leg]
                matrix[:3, 3] = knee + self.pole_distances[leg] * bend
                result[pole] = matrix
        return result


def _used_poles(obj):
    """Bones of ``obj`` an acting IK constraint (not muted, some influence) takes as its pole: a pole control no
    constraint uses (Rigify's ``thigh_ik_target.L`` while its Pole Vector switch is off) is left alone, as the
    rig leaves it, and never keyed."""
    return {c.pole_subtarget for pose_bone in obj.pose.bones for c in pose_bone.constraints
            if c.type == "IK" and not c.mute and c.influence > 0.0 and c.pole_target == obj and c.pole_subtarget}


def ik_stretch(obj, legs):
    """Per leg of ``legs`` (its target control, hip bone and ankle bone: the chain from the hip's head to the
    ankle's tail), ``_stretchy``'s (names, reach): the bones of the rig's IK chains the control moves that have
    some IK Stretch, and the reach of those chains (``RigSetup.ik_stretch``; SAFE_REACH of it caps the walk's
    leg: ``WalkerConfig.max_reach``)."""
    followers = _followers(obj)
    return tuple(_stretchy(obj, _moved_by(followers, target), hip, ankle) for target, hip, ankle in legs)


def _stretchy(obj, moved, hip, ankle):
    """(names, reach) of one leg: the bones with some IK Stretch in the chains of ``obj``'s IK constraints with
    Stretch on whose target is in ``moved`` (the bones that move with the leg's target control, ``_moved_by``;
    muted constraints too: a switch may turn them on), and the shortest length of those chains that run from the
    leg's ``hip`` bone's head to the ``ankle`` bone's tail at rest (inf without one): beyond SAFE_REACH of it the
    walk's leg is too straight for the rig to follow without stretching (Rigify's front paw turns its foot 80 %
    toward the knee of such a chain, and its wrist then lies beyond the reach of thigh and shin: the module's
    note)."""
    bones = obj.data.bones
    start, end = np.array(bones[hip].head_local), np.array(bones[ankle].tail_local)
    found, reach = [], np.inf
    for pose_bone in obj.pose.bones:
        for constraint in pose_bone.constraints:
            if constraint.type != "IK" or not constraint.use_stretch or constraint.target != obj \
                    or constraint.subtarget not in moved:
                continue
            bone, chain = pose_bone, []
            while bone is not None and (constraint.chain_count <= 0 or len(chain) < constraint.chain_count):
                chain.append(bone.name)
                bone = bone.parent
            found += [n for n in chain if obj.pose.bones[n].ik_stretch > 0.0 and n not in found]
            length = sum(bones[n].length for n in chain)
            aim = np.array(bones[constraint.subtarget].head_local)  # where the IK puts the chain's end
            if max(np.linalg.norm(np.array(bones[chain[-1]].head_local) - start),
                   np.linalg.norm(aim - end)) < 1e-3 * length:
                reach = min(reach, length)
    return tuple(found), reach


def _followers(obj):
    """{bone: names of the bones that follow it}: its children and the bones with a constraint that targets it (in
    ``obj``; Rigify's leg IK aims at a bone under the heel control, which hangs from the end of a second IK chain
    aimed at a bone under the foot control)."""
    out = {}
    for pose_bone in obj.pose.bones:
        if pose_bone.parent is not None:
            out.setdefault(pose_bone.parent.name, []).append(pose_bone.name)
        for constraint in pose_bone.constraints:
            for target in getattr(constraint, "targets", None) or (constraint,):
                if getattr(target, "target", None) == obj and getattr(target, "subtarget", ""):
                    out.setdefault(target.subtarget, []).append(pose_bone.name)
    return out


def _moved_by(followers, name):
    """The bones that move with bone ``name``: it and, in turn, the ``followers`` of each."""
    moved, stack = {name}, [name]
    while stack:
        for other in followers.get(stack.pop(), ()):
            if other not in moved:
                moved.add(other)
                stack.append(other)
    return moved


def _bend(hip, knee, ankle):
    """Unit direction of ``knee``'s offset from the line ``hip``-``ankle``, or None for a straight leg."""
    axis = ankle - hip
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return None
    axis = axis / length
    offset = knee - hip
    offset = offset - axis * float(offset @ axis)
    size = float(np.linalg.norm(offset))
    return offset / size if size > 1e-6 * length else None


def _knee(joints):
    """Index of the interior joint farthest from the line from the hip to the ankle at rest (the knee), None for
    a chain of one bone or a straight one."""
    best, farthest = None, 0.0
    for k in range(1, len(joints) - 1):
        axis = joints[-1] - joints[0]
        axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
        offset = joints[k] - joints[0]
        distance = float(np.linalg.norm(offset - axis * float(offset @ axis)))
        if distance > farthest:
            best, farthest = k, distance
    return best

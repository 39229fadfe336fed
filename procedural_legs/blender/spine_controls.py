"""The spine bend in Controls output (issue 13 item 3 on production rigs): the leg groups of ``core.spine`` bent
through the bones the rig offers for it, never through bones its constraints override.

In Bone Rotations output the spine bones between the leg groups turn (``rig_config.spine_groups``,
``pose.SpineWriter``). In Controls output a production rig's spine bones follow its controls: on a Rigify-generated
quadruped the fore legs hang (ORG-shoulder, ORG-spine.008, tweak_spine.008, MCH-pivot, spine_fk.008) from
MCH-spine.008, which copies the ``chest`` control (Local space, full influence), and the hind legs (ORG-spine.005,
tweak_spine.005) from the FK chain spine_fk.007-.004 under MCH-spine.007-.004, each of which copies a quarter of the
``hips`` control; both hang from ``torso`` (the body control): the two groups branch at the body.

``control_groups`` picks which group the body carries and, for the other, its *handles*: visible bones free of
constraints (controls the animator sees) whose turn about the body's across axis through their heads turns the
group's bone (``key``) about the same point by a known share of it and the carried group not at all (``_share``:
the copy constraints' influences along the way, blended linearly, exact where every bone whose share changes has
its head on the handle's). A run of bones that each turn the group by all of their turn (an FK chain) shares the
bend as a spine's bones do; otherwise one control that turns it in part gets the bend divided by its share (the
``gains``). Of the two ways round, the one whose first handle lies farther from its group's hips: on Rigify's
quadruped the torso carries the fore legs and spine_fk.006, .005 and .004 bend the hind legs (their heads 0.32 m to
0.0 m from the hind hips; tweak_spine.005, on spine_fk.004's head, adds nothing), where ``chest`` would turn the fore
legs by half its turn (MCH-pivot blends in the hind side's) about a pivot 0.16 m from their hips, which turns them
more than it lifts them (12 cm up would take 37 degrees, past ``core.spine.MAX_BEND``).

A rig whose spine bones are free (its leg groups along one chain of bones without constraints: ``spine_groups``)
bends those bones, as in Bone Rotations output; where they follow controls, those controls are its handles, as
above. Anything else (more than two groups that branch, a spine no visible free bone turns exactly) keeps its spine
rigid, and ``control_groups`` says why (the Preview panel shows it with the walk's notes).
"""

import numpy as np

from .rig import active_constraints

MIN_SHARE = 0.25  # a handle turning its group by less than this share of its own turn is none
_COPIES = ("COPY_TRANSFORMS", "COPY_ROTATION")
_SAME = 1e-4  # m, and rest matrix entries: two bones' heads (orientations) this close are the same


def control_groups(obj, body_bone, keys, chains, found):
    """``(groups, gains, note)``: the leg groups of Controls output's spine, as ``rig_config.spine_groups`` gives
    them (``(group per leg, bones turning per group)``, () for a rigid spine), per group the gain from the core's
    bend to each of its bones' turns (a tuple per group), and why the spine stays rigid (None: it bends, or the legs
    share one group). ``keys`` (per leg its group's bone, None: the body), ``chains`` ({key: the bones from the body to
    it, body side first}) and ``found`` (what ``spine_groups`` makes of them) come from ``rig_config``."""
    distinct = list(dict.fromkeys(keys))
    if len(distinct) < 2:
        return (), (), None
    driven = []
    if found:  # one chain of spine bones: they turn themselves when the rig leaves them free
        legs, bending = found
        driven = [name for names in bending for name in names if active_constraints(obj.pose.bones[name])]
        if not driven:
            return found, tuple(tuple(1.0 for _ in names) for names in bending), None
    if len(distinct) > 2:
        why = f"spine bone '{driven[0]}' is driven by constraints" if driven else \
            f"the legs hang from {len(distinct)} branches of the rig"
        return (), (), f"Bend Spine: {why}, so the spine stays rigid in Controls output"
    bones = obj.data.bones
    options = []
    for carried, bent in (distinct, distinct[::-1]):  # which group the body carries, which one the handles bend
        found = _handles(obj, chains[bent], chains[carried], bent, carried)
        if found is not None:  # the lever: from the first handle's head (the bend's outermost joint) to the group
            lever = float(np.linalg.norm(_key_head(obj, bent) - np.array(bones[found[0][0]].head_local)))
            options.append((lever, carried, bent, found))
    if not options:
        return (), (), ("Bend Spine: no control of the rig turns one group of legs and leaves the other (its spine "
                        "bones follow constraints), so the spine stays rigid in Controls output")
    # The longest lever: a bend about a joint next to its group's hips turns them more than it lifts them
    # (Rigify's chest turns its fore legs about a pivot 0.16 m from them: 12 cm up would take 37 degrees).
    _, carried, bent, (names, share) = max(options, key=lambda o: o[0])
    order = (carried, bent)
    return ([order.index(k) for k in keys], ((), names)), ((), (1.0 / share,) * len(names)), None


def _key_head(obj, key):
    return np.array(obj.data.bones[key].head_local) if key is not None else np.zeros(3)


def _handles(obj, chain, other, key, other_key):
    """``(bones, share)``: what turns the group of ``key`` (along ``chain``, body side first) about the body's across
    axis and the group of ``other_key`` (along ``other``) not at all, exactly (``_share``); None without one. Every
    visible bone of ``chain`` free of constraints that turns ``key`` by all of its own turn (FK controls: the bend
    is shared among them as among a spine's bones), else the first visible free bone (each bone's copy targets, then
    the bone itself) that turns it by ``share`` >= MIN_SHARE of its turn (a control the spine follows in part)."""
    if key is None:
        return None
    bones, pose_bones = obj.data.bones, obj.pose.bones
    whole, part, seen = [], None, set()
    for name in chain:
        targets = [c.subtarget for c in active_constraints(pose_bones[name])
                   if c.type in _COPIES and getattr(c, "target", None) == obj and c.subtarget in bones]
        for candidate in (*targets, name):
            if candidate in seen or candidate in other or active_constraints(pose_bones[candidate]) \
                    or not _visible(bones[candidate]):
                continue
            seen.add(candidate)
            share = _share(obj, key, candidate, {})
            if share is None or share < MIN_SHARE or (other_key is not None and _share(obj, other_key, candidate, {})):
                continue
            if share == 1.0 and candidate == name:
                if not whole or not _same_head(bones[whole[-1]], bones[name]):  # (a tweak on an FK bone's head
                    whole.append(name)  # turns about the same point: nothing more)
            elif part is None:
                part = ((candidate,), share)
    return (tuple(whole), 1.0) if whole else part


def _visible(bone):
    """A bone the animator sees (a control): not hidden, in a visible bone collection when it is in any."""
    collections = getattr(bone, "collections", ())
    return not bone.hide and (not len(collections) or any(c.is_visible for c in collections))


def _share(obj, name, handle, memo):
    """The share of a turn of bone ``handle`` about its head by which bone ``name`` turns about the same point (0:
    not at all), or None when that is not exact: the copy constraints (Copy Transforms, Copy Rotation; Replace,
    World or Local space on both sides) blend their targets' shares by their influence (Local space: the target's
    own turn on top of the parent's), which holds only where every bone whose share differs from its parent's has
    its head on the handle's (and, copying in Local space, the rest orientation of its target); any other
    constraint on a bone that turns, or that follows a bone that turns, is not modelled."""
    if name == handle:
        return 1.0
    if name in memo:
        return memo[name]
    memo[name] = None  # a constraint cycle: not exact
    bones = obj.data.bones
    bone = bones[name]
    parent = _share(obj, bone.parent.name, handle, memo) if bone.parent is not None else 0.0
    share = parent
    for constraint in active_constraints(obj.pose.bones[name]):
        if share is None:
            break
        target = getattr(constraint, "subtarget", "") if getattr(constraint, "target", None) == obj else ""
        followed = _share(obj, target, handle, memo) if target in bones else 0.0
        local = constraint.type in _COPIES and constraint.owner_space == constraint.target_space == "LOCAL"
        if local and followed is not None and target in bones:  # the target's own turn, on top of this bone's parent
            above = bones[target].parent
            carried = _share(obj, above.name, handle, memo) if above is not None else 0.0
            followed = None if carried is None else followed - carried
        if followed is None:
            share = None
        elif followed == (0.0 if local else share):
            continue  # the handle's turn reaches this bone through its parent alone
        elif constraint.type not in _COPIES or not _copies_whole_rotation(constraint):
            share = None
        elif local and _same_rest(bone, bones[target]):
            share = share + constraint.influence * followed
        elif constraint.owner_space == constraint.target_space == "WORLD":
            share = (1.0 - constraint.influence) * share + constraint.influence * followed
        else:
            share = None
    if share is not None and share != parent and not _same_head(bone, bones[handle]):
        share = None
    memo[name] = share
    return share


def _copies_whole_rotation(constraint):
    if getattr(constraint, "mix_mode", "REPLACE") != "REPLACE":
        return False
    if constraint.type == "COPY_ROTATION":
        return (constraint.use_x and constraint.use_y and constraint.use_z
                and not (constraint.invert_x or constraint.invert_y or constraint.invert_z))
    return True


def _same_head(a, b):
    return float(np.linalg.norm(np.array(a.head_local) - np.array(b.head_local))) < _SAME


def _same_rest(a, b):
    return float(np.abs(np.array(a.matrix_local) - np.array(b.matrix_local)).max()) < _SAME

"""Find the legs of an armature nobody described to us, from the geometry of its rest pose.

``find_legs`` is pure (numpy only, no bpy) and works on ``(name, parent, head, tail)`` tuples, so it is
tested in milliseconds; ``bones_of(obj)`` reads those tuples from an armature object.

The rules, in order:

1. Heights are measured along the armature axis nearest to world up (``upright_frame``): an armature
   built Y-up and rotated upright (FBX) has its feet at the bottom, a rig tilted on a slope keeps its
   own up, and scale does not matter (every tolerance is relative to the rig's height).
2. The ground is the lowest bone point of the rig; a point *touches* the ground when it is within
   ``GROUND_TOLERANCE`` of the rig's height above it.
3. A *foot* is a bone whose tail touches the ground and whose head does not (it comes down to the
   ground), and that has no foot above it. Bones below a foot (toes, paws, fingers, a flat toe bone
   lying on the ground) belong to that foot's leg; they are never separate legs.
4. The leg is counted up from the foot until the bone that carries another leg or is the root (the
   body, the spine, the pelvis), at most ``MAX_CHAIN`` bones. A first bone named like a limb girdle
   (shoulder, clavicle, scapula, hip, pelvis) stays with the body, as long as two bones remain.
5. Everything that does not come down to the ground (tails, necks and heads, arms) is skipped by
   geometry, whatever its name; it is reported with the height it ends at.
6. The leg is split into chain and foot (``foot_bones``): its *foot line* is the tip bone and, below it, the
   bone whose head sits on its tail (toes, pastern, hoof; side bones like a heel are not on the line);
   the foot is the line's last bones whose heads lie within ``FOOT_HEIGHT`` of the hip's height above the
   ground (at most ``MAX_FOOT`` and leaving ``MIN_CHAIN`` bones above the ankle): a human's foot and toe,
   a dog's toe (digitigrade), a horse's pastern and hoof (unguligrade), none for a spider's tarsus.
7. A Rigify-generated rig (``ORG-`` and ``DEF-`` bones) walks on its deform skeleton: its legs are found on
   the ``DEF-`` bones only (twist segments included in the chain; a paw's third limb bone, which the rig's own IK
   bends, always in the chain), and each records the rig's IK foot
   control (``foot_ik.L``) and pole (``thigh_ik_target.L``) when they exist; its ``torso`` control carries
   the body. ``ORG-``/``MCH-`` bones and the control bones never become legs. A plain rig with IK
   constraints (``ik_chains``) gets one leg per constraint that comes down to the ground: the constraint's
   bone and its ``chain_count`` bones, with its target and pole bones recorded as controls. Legs found
   with controls walk through them (Controls output, ``ops.detect_legs``).
8. Legs are paired by mirrored names (``.L``/``.R``, ``_l``/``_r``, ``-L``, ``Left``/``Right``, ``L_``
   prefixes...) and, for names without a side, by mirrored position (x -> -x). Pairs are numbered front
   (+Y) to back; the side comes from the name, else from x (+X is the creature's left, as in
   ``creatures``).
9. The rig's weight (its bones' midpoints, weighted by their lengths) should stand over its feet: when it lies
   outside the feet's support (the convex hull of the legs' points that touch the ground: soles, toes, hooves) by
   more than ``BALANCE_WARNING`` of a leg's length, the chains found may not be legs (a shark's side fins) and the
   operator says so (``Detection.balance``).
"""

import dataclasses
import re
from dataclasses import dataclass

import numpy as np

from ..core.metrics import stability_margin
from .rig import RigError

GROUND_TOLERANCE = 0.05  # share of the rig's height within which a point touches the ground
MAX_CHAIN = 5
MIN_CHAIN = 2
GIRDLE_WORDS = ("shoulder", "clavicle", "scapula", "collar", "pelvis", "hip")
FOOT_HEIGHT = 0.2  # share of the hip's height above the ground under which a foot bone's head lies
SOLE_HEIGHT = 0.03  # share of the hip's height above a foot's lowest point within which a point is its sole
MAX_FOOT = 3
MAX_DEFORM_CHAIN = 8  # a deform chain with twist segments (the leg setting's own maximum)
MECHANISM_PREFIXES = ("ORG-", "DEF-", "MCH-")  # Rigify's bones nobody animates
RIGIFY_BODY = "torso"  # the control of a Rigify-generated rig that carries the body
BALANCE_WARNING = 0.25  # legs' lengths the rig's weight may lie outside its feet's support before Detect warns

# (regex, side) tried in order on the bone name; group "stem" must remain once the side token is removed.
_SIDE_PATTERNS = (
    (re.compile(r"^(?P<a>.*?)(?P<sep>[._\- ])(?P<tok>[LlRr])(?P<b>[._\- ]\d+)?$"), None),
    (re.compile(r"^(?P<tok>[LlRr])(?P<sep>[._\- ])(?P<b>.+)$"), None),
    (re.compile(r"^(?P<a>.*?)(?P<tok>left|right|Left|Right|LEFT|RIGHT)(?P<b>.*)$"), None),
)


@dataclass(frozen=True)
class DetectedLeg:
    """A leg proposed by ``find_legs``: its bones root first (the last is the foot), side and pair."""

    bones: tuple
    side: str  # LEFT, RIGHT or CENTER
    group: int  # legs with the same group are mirror partners; every leg has a group >= 1
    below_foot: tuple = ()  # toes, paws, fingers under the foot: part of the leg, moved with the foot
    foot_bones: int = 0  # the foot line's last bones below the ankle (0: the tip's tail is the foot)
    foot_line: tuple = ()  # the bones below the tip on its foot line (rule 6)
    target_control: str = ""  # the rig's IK control for this foot, if it has one
    pole_control: str = ""

    @property
    def tip_bone(self):
        return self.bones[-1]

    @property
    def chain_length(self):
        return len(self.bones)


@dataclass(frozen=True)
class Skipped:
    """A bone chain that is not a leg, and why (for the operator's report)."""

    bone: str
    reason: str


@dataclass(frozen=True)
class Detection:
    legs: list
    skipped: list
    ground: float  # world height of the ground the legs reach
    body_control: str = ""  # the rig's control that carries the body (Rigify's torso), if it has one
    balance: float = 0.0  # the rig's weight inside its feet's support (rule 9), in legs' lengths; < 0 outside

    @property
    def off_balance(self):
        """The rig's weight lies so far outside its feet that the legs found may not be legs (rule 9)."""
        return self.balance < -BALANCE_WARNING


def name_side(name):
    """(side, mirror key) from a bone name: ('LEFT', 'leg1.*') for 'leg1.L'; (None, name) without a side."""
    for pattern, _ in _SIDE_PATTERNS:
        match = pattern.match(name)
        if not match:
            continue
        token = match.group("tok")
        side = "LEFT" if token[0] in "Ll" else "RIGHT"
        start, end = match.span("tok")
        placeholder = "*" if len(token) == 1 else "<side>"
        return side, name[:start] + placeholder + name[end:]
    return None, name


def _is_girdle(name):
    lowered = name.lower()
    return any(word in lowered for word in GIRDLE_WORDS) and "thigh" not in lowered


def find_legs(bones, matrix=None, up=(0.0, 0.0, 1.0), *, tolerance=GROUND_TOLERANCE, max_chain=MAX_CHAIN,
              ik_chains=()):
    """Legs of a rig from ``bones``: ``(name, parent or None/'', head, tail)`` in armature space.

    ``matrix``: the object's 4x4 world matrix, ``up``: world up; they choose the rig's upright frame,
    in which heights, sides (+X left) and order (+Y forward) are measured. ``ik_chains``: the rig's IK
    constraints as ``(bone, chain_count, target bone, pole bone)`` (rule 7). Returns a ``Detection``."""
    bones = [(str(n), p or None, np.asarray(h, dtype=np.float64), np.asarray(t, dtype=np.float64))
             for n, p, h, t in bones]
    if not bones:
        return Detection([], [], 0.0)
    names = {b[0] for b in bones}
    if any(n.startswith("DEF-") for n in names) and any(n.startswith("ORG-") for n in names):
        detection = _deform_legs(bones, matrix, up, tolerance, ik_chains)
    else:
        detection = _ik_legs(bones, matrix, up, tolerance, ik_chains) if ik_chains else None
        if detection is None or not detection.legs:
            detection = _geometric_legs(bones, matrix, up, tolerance, max_chain)
    return dataclasses.replace(detection, balance=_balance(bones, detection.legs, upright_frame(matrix, up),
                                                                       tolerance))


def _balance(bones, legs, frame, tolerance):
    """Rule 9: the signed distance of the rig's weight inside its feet's support on the ground plane (the convex
    hull of the legs' points that touch the ground: toes, heels, hooves), divided by the legs' mean length (0
    without two legs: one foot has no support to judge)."""
    if len(legs) < 2:
        return 0.0
    by_name = {n: (h, t) for n, _, h, t in bones}
    lengths = np.array([float(np.linalg.norm(t - h)) for _, _, h, t in bones])
    points = np.array([p for _, _, h, t in bones for p in (h, t)]) @ frame.T
    touch = points[:, 2].min() + tolerance * np.ptp(points[:, 2])
    weight = ((points[0::2] + points[1::2]) / 2 * lengths[:, None]).sum(axis=0) / max(lengths.sum(), 1e-12)
    soles, reach = [], []
    for leg in legs:
        leg_points = np.array([p for n in leg.bones + leg.foot_line + leg.below_foot for p in by_name[n]]) @ frame.T
        low = leg_points[leg_points[:, 2] <= touch]
        soles.append(low[:, :2] if len(low) else leg_points[np.argmin(leg_points[:, 2]), None, :2])
        reach.append(sum(float(np.linalg.norm(by_name[n][1] - by_name[n][0])) for n in leg.bones))
    return stability_margin(np.concatenate(soles), weight[:2]) / max(float(np.mean(reach)), 1e-12)


def _deform_legs(bones, matrix, up, tolerance, ik_chains=()):
    """Rule 7 on a Rigify-generated rig: legs on the DEF- bones, controls named after them."""
    names = {b[0] for b in bones}
    ik_owners = {owner for owner, _, _, _ in ik_chains}
    deform = [(n, p if p and p.startswith("DEF-") else None, h, t) for n, p, h, t in bones if n.startswith("DEF-")]
    found = _geometric_legs(deform, matrix, up, tolerance, MAX_DEFORM_CHAIN, all_bones=bones, stem=_segment_stem)
    legs = []
    for leg in found.legs:
        stems = [_segment_stem(n[len("DEF-"):]) for n in leg.bones + leg.foot_line]
        # Rigify's limb rigs give the IK foot control a heel control beside it; a toe control has none.
        candidates = [s for s in reversed(stems) if _side_suffixed(s, "_ik") in names]
        with_heel = [s for s in candidates if _side_suffixed(s, "_heel_ik") in names]
        target = _side_suffixed((with_heel or candidates)[0], "_ik") if candidates else ""
        pole = _side_suffixed(stems[0], "_ik_target") if target else ""
        legs.append(_replace(leg, target_control=target, pole_control=pole if pole in names else "",
                             foot_bones=min(leg.foot_bones, _paw_foot(stems, ik_owners))))
    return Detection(legs, found.skipped, found.ground, RIGIFY_BODY if RIGIFY_BODY in names else "")


def _paw_foot(stems, ik_owners):
    """Rule 7's foot of a Rigify paw: the bones of the leg's line (``stems``: its DEF bones' stems, hip first) below
    the paw's third limb bone, which the rig's own IK bends (the IK constraint of a second chain, on
    ``MCH-forearm_ik2.L``, turns it) and so the walk solves in the chain: the cat's low wrist put its hand in the
    foot by rule 6, and its deform wrist then stood 12 mm off where the walk laid it. A line without such a
    constraint: no limit."""
    for k in range(len(stems) - 1):
        if stems[k + 1] != stems[k] and "MCH-" + _side_suffixed(stems[k], "_ik2") in ik_owners:
            third = stems[k + 1]
            below = [i for i in range(k + 1, len(stems)) if stems[i] != third]
            return len(stems) - below[0] if below else 0
    return len(stems)


def _ik_legs(bones, matrix, up, tolerance, ik_chains):
    """Rule 7 on a plain rig: one leg per IK constraint whose chain comes down to the ground."""
    by_name = {b[0]: b for b in bones}
    frame = upright_frame(matrix, up)
    heights = [float(frame[2] @ p) for _, _, h, t in bones for p in (h, t)]
    ground, span = min(heights), max(heights) - min(heights)
    if span <= 1e-9:
        return Detection([], [], ground)
    limit = ground + tolerance * span
    children = {n: [] for n in by_name}
    for n, p, _, _ in bones:
        if p in children:
            children[p].append(n)
    legs, seen = [], set()
    for owner, count, target, pole in ik_chains:
        if owner not in by_name or owner in seen:
            continue
        chain = [owner]
        while by_name[chain[-1]][1] in by_name and (count <= 0 or len(chain) < count) \
                and len(chain) < MAX_DEFORM_CHAIN:
            chain.append(by_name[chain[-1]][1])
        chain.reverse()
        below, stack = [], list(children[owner])
        while stack:
            n = stack.pop()
            below.append(n)
            stack.extend(children[n])
        lowest = min(float(frame[2] @ by_name[n][3]) for n in [owner] + below)
        if len(chain) < MIN_CHAIN or lowest > limit:
            continue  # an arm, a neck: its chain does not come down to the ground
        seen.add(owner)
        legs.append((tuple(chain), tuple(sorted(below)), target or "", pole or ""))
    paired = _pair([(c, b) for c, b, _, _ in legs], by_name, span, frame)
    controls = {c: (t, p) for c, _, t, p in legs}
    result = []
    for leg in paired:
        target, pole = controls[leg.bones]
        line = tuple(_foot_line(leg.tip_bone, by_name, children, span))
        feet = _foot_count(leg.bones, line, by_name, frame, ground)
        result.append(_replace(leg, foot_bones=feet, foot_line=line, target_control=target, pole_control=pole))
    return Detection(result, [], ground)


def _replace(leg, **changes):
    values = {k: getattr(leg, k) for k in DetectedLeg.__dataclass_fields__}
    values.update(changes)
    return DetectedLeg(**values)


def _segment_stem(name):
    """'foot.L' from 'foot.L.001' (a Rigify twist segment), the name itself otherwise."""
    return re.sub(r"\.\d{3}$", "", name)


def _side_suffixed(name, suffix):
    """``name`` with ``suffix`` before its side token: 'foot_ik.L' from 'foot.L'; '' without a side."""
    for pattern, _ in _SIDE_PATTERNS[:1]:
        match = pattern.match(name)
        if match:
            return f"{match.group('a')}{suffix}{match.group('sep')}{match.group('tok')}"
    return ""


def _foot_line(tip, by_name, children, span):
    """Bones below ``tip`` on its line (rule 6): each the child whose head sits on its parent's tail."""
    line, node = [], tip
    while True:
        tail = by_name[node][3]
        onto = [c for c in children[node] if float(np.linalg.norm(by_name[c][2] - tail)) <= 1e-3 * span]
        if not onto:
            return line
        node = max(onto, key=lambda c: float(np.linalg.norm(by_name[c][3] - by_name[c][2])))
        line.append(node)


def _foot_count(chain, line, by_name, frame, ground, stem=None):
    """How many of the foot line's last bones (chain then ``line``) are the foot (rule 6). ``stem`` names
    the bone a segment belongs to: a bone's twist segments are one bone, measured at the first one's head."""
    path = list(chain) + list(line)
    hip = float(frame[2] @ by_name[chain[0]][2]) - ground
    if hip <= 1e-9:
        return 0
    groups = []
    for name in path:
        if groups and stem is not None and stem(name) == stem(groups[-1][0]):
            groups[-1].append(name)
        else:
            groups.append([name])
    count = 0
    for group in reversed(groups[1:]):
        head = float(frame[2] @ by_name[group[0]][2]) - ground
        if head > FOOT_HEIGHT * hip or count + len(group) > min(MAX_FOOT, len(path) - MIN_CHAIN):
            break
        count += len(group)
    return count


def _geometric_legs(bones, matrix, up, tolerance, max_chain, all_bones=None, stem=None):
    """Rules 1-6 on ``bones``; ``all_bones`` (default ``bones``) set the ground and the rig's height;
    ``stem``: see ``_foot_count``."""
    by_name = {b[0]: b for b in bones}
    parent = {n: (p if p in by_name else None) for n, p, _, _ in bones}
    children = {n: [] for n in by_name}
    for n, p in parent.items():
        if p is not None:
            children[p].append(n)

    frame = upright_frame(matrix, up)

    def height(point):
        return float(frame[2] @ point)

    head_h = {n: height(h) for n, _, h, _ in bones}
    tail_h = {n: height(t) for n, _, _, t in bones}
    everything = [height(p) for _, _, h, t in (all_bones or bones) for p in (h, t)]
    ground, top = min(everything), max(everything)
    span = top - ground
    if span <= 1e-9:
        return Detection([], [Skipped(n, "the rig is flat") for n in by_name], ground)
    limit = ground + tolerance * span

    def ancestors(name):
        node = parent[name]
        while node is not None:
            yield node
            node = parent[node]

    descends = {n for n in by_name if tail_h[n] <= limit < head_h[n]}
    feet = [n for n in by_name if n in descends and not any(a in descends for a in ancestors(n))]
    foot_set = set(feet)
    # Every bone that carries a foot (for stopping a chain at the body): ancestor -> number of feet below.
    carried = {}
    for foot in feet:
        for a in ancestors(foot):
            carried[a] = carried.get(a, 0) + 1

    def _continues(node, child):
        # The body is the bone that carries more than this leg, or that branches into more than leaves.
        if carried.get(node, 0) != 1:
            return False
        others = [c for c in children[node] if c != child]
        if any(children[o] for o in others):
            return False
        return not (parent[node] is None and others)

    legs, skipped = [], []
    for foot in feet:
        chain = [foot]
        node = parent[foot]
        while node is not None and len(chain) < max_chain and _continues(node, chain[-1]):
            chain.append(node)
            node = parent[node]
        chain.reverse()
        if len(chain) > MIN_CHAIN and _is_girdle(chain[0]):
            chain = chain[1:]
        if len(chain) < MIN_CHAIN:
            skipped.append(Skipped(foot, f"reaches the ground but its chain has only {len(chain)} bone"))
            continue
        below = []
        stack = list(children[foot])
        while stack:
            n = stack.pop()
            below.append(n)
            stack.extend(children[n])
        legs.append((tuple(chain), tuple(sorted(below))))

    # Report the ends that do not reach the ground (leaves not under a foot).
    in_legs = {n for chain, below in legs for n in chain + below} | foot_set
    for n in by_name:
        if not children[n] and n not in in_legs and not any(a in foot_set for a in ancestors(n)):
            skipped.append(Skipped(n, f"ends {tail_h[n] - ground:.3g} m above the ground"))

    result = []
    for leg in _pair(legs, by_name, span, frame):
        line = tuple(_foot_line(leg.tip_bone, by_name, children, span))
        feet = _foot_count(leg.bones, line, by_name, frame, ground, stem)
        result.append(_replace(leg, foot_bones=feet, foot_line=line))
    return Detection(result, skipped, ground)


def nearest_up_axis(matrix=None, up=(0.0, 0.0, 1.0)):
    """The name (``props.UP_AXES``) of the armature axis nearest to world ``up`` once the object's ``matrix`` is
    applied: "Y" for an armature built Y-up and rotated 90 degrees (an FBX import); "Z" for one tilted on a slope."""
    m = np.eye(4) if matrix is None else np.asarray(matrix, dtype=np.float64)
    direction = np.linalg.solve(m[:3, :3], np.asarray(up, dtype=np.float64))
    axis = int(np.argmax(np.abs(direction)))
    return ("-" if direction[axis] < 0.0 else "") + "XYZ"[axis]


def upright_rotation(up_axis):
    """3x3 rotation from armature space to the upright frame of a rig standing on its ``up_axis`` (a ``props.UP_AXES``
    name; rows: left, forward, up). Left and forward follow from the smallest turn that takes that axis to +Z."""
    u = np.zeros(3)
    u["XYZ".index(up_axis[-1])] = -1.0 if up_axis.startswith("-") else 1.0
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c > 1.0 - 1e-9:
        return np.eye(3)
    if c < -1.0 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])  # upside down: half a turn about X
    v = np.cross(u, z)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def upright_frame(matrix=None, up=(0.0, 0.0, 1.0)):
    """3x3 rotation from armature space to the rig's upright frame where it stands now (``nearest_up_axis``):
    what Detect Legs measures heights along."""
    return upright_rotation(nearest_up_axis(matrix, up))


def rig_upright(obj):
    """The upright frame the walk uses for ``obj``: its stored ``up_axis`` (set when its first leg is added, from
    where it stood then), so the walk never depends on the frame it was set up on (a rig keyed to roll over)."""
    return upright_rotation(obj.procedural_legs.up_axis)


def _pair(legs, by_name, span, frame):
    """DetectedLegs with sides and mirror groups, ordered front to back, left before right."""
    tips = {chain[-1]: frame @ by_name[chain[-1]][3] for chain, _ in legs}
    info = []
    for chain, below in legs:
        tip = chain[-1]
        side, key = name_side(tip)
        x = tips[tip][0]
        if side is None:
            side = "LEFT" if x > 1e-4 * span else "RIGHT" if x < -1e-4 * span else "CENTER"
            key = None
        info.append({"chain": chain, "below": below, "side": side, "key": key, "mate": None})
    # Mirrored names first, then mirrored positions for whatever is left.
    for i, a in enumerate(info):
        for j in range(i + 1, len(info)):
            b = info[j]
            if a["mate"] is None and b["mate"] is None and a["key"] is not None and a["key"] == b["key"] \
                    and a["side"] != b["side"]:
                a["mate"], b["mate"] = j, i
    tolerance = 0.05 * span
    for i, a in enumerate(info):
        if a["mate"] is not None or a["side"] == "CENTER":
            continue
        best, best_distance = None, tolerance
        mirrored = tips[a["chain"][-1]] * np.array([-1.0, 1.0, 1.0])
        for j, b in enumerate(info):
            if j == i or b["mate"] is not None or b["side"] == a["side"] or b["side"] == "CENTER":
                continue
            distance = float(np.linalg.norm(tips[b["chain"][-1]] - mirrored))
            if distance < best_distance:
                best, best_distance = j, distance
        if best is not None:
            a["mate"], info[best]["mate"] = best, i
    # Groups front (+Y) to back.
    units, seen = [], set()
    for i, a in enumerate(info):
        if i in seen:
            continue
        members = [i] if a["mate"] is None else [i, a["mate"]]
        seen.update(members)
        forward = float(np.mean([tips[info[k]["chain"][-1]][1] for k in members]))
        units.append((-forward, min(members), members))
    units.sort(key=lambda u: (round(u[0] / (1e-3 * span)), u[1]))
    side_order = {"LEFT": 0, "CENTER": 1, "RIGHT": 2}
    result = []
    for group, (_, _, members) in enumerate(units, start=1):
        for k in sorted(members, key=lambda k: side_order[info[k]["side"]]):
            result.append(DetectedLeg(info[k]["chain"], info[k]["side"], group, info[k]["below"]))
    return result


def bones_of(obj):
    """``(name, parent, head, tail)`` of every bone of armature ``obj`` in rest armature space."""
    return [(b.name, b.parent.name if b.parent else None, tuple(b.head_local), tuple(b.tail_local))
            for b in obj.data.bones]


def ik_chains_of(obj):
    """``(bone, chain_count, target bone, pole bone)`` of every enabled IK constraint of ``obj`` aimed
    at a bone of ``obj`` itself."""
    chains = []
    for pose_bone in obj.pose.bones:
        for constraint in pose_bone.constraints:
            if constraint.type == "IK" and constraint.enabled and constraint.target == obj and constraint.subtarget:
                pole = constraint.pole_subtarget if constraint.pole_target == obj else ""
                chains.append((pose_bone.name, constraint.chain_count, constraint.subtarget, pole))
    return chains


def foot_split(obj, tip_bone, chain_length, foot_bones):
    """``(chain, foot)`` bone names of a leg of ``obj``: the chain from hip to ankle and the foot below it
    (rule 6: the last ``foot_bones`` bones of the chain followed by the tip's foot line)."""
    bones = {b.name: b for b in obj.data.bones}
    chain = [tip_bone]
    while len(chain) < chain_length and bones[chain[-1]].parent is not None:
        chain.append(bones[chain[-1]].parent.name)
    chain.reverse()
    tuples = {name: (name, None, np.asarray(b.head_local), np.asarray(b.tail_local)) for name, b in bones.items()}
    children = {name: [c.name for c in b.children] for name, b in bones.items()}
    heights = [p[2] for b in bones.values() for p in (b.head_local, b.tail_local)]
    span = max(max(heights) - min(heights), 1e-9)
    path = chain + _foot_line(tip_bone, tuples, children, span)
    split = max(0, len(path) - max(0, foot_bones))
    return path[:split], path[split:]


def foot_rest(obj, tip_bone, chain_length, foot_bones):
    """``(chain, foot, points, sole)`` of a leg of ``obj`` at rest (armature space, up its ``rig_upright``'s up):
    ``foot_split``'s names; ``points`` (len(foot) + 1, 3) the ankle (the chain's end) and each foot bone's tail;
    ``sole`` (S, 3) the heads and tails of the foot bones and of every bone below them (a heel, a paw's toes; for the
    deform bones of a Rigify-generated rig, those below their ORG- twins too: the heel) that lie within
    ``SOLE_HEIGHT`` of the hip's height above the lowest of them. Without foot bones ``points`` and ``sole``
    are None. Raises RigError when the foot leaves no chain above it."""
    chain, foot = foot_split(obj, tip_bone, chain_length, foot_bones)
    if not foot:
        return chain, foot, None, None
    if not chain:
        raise RigError(f"its {len(foot)} foot bones leave no chain above the foot (Foot Bones at most "
                       f"{len(foot) - 1})")
    bones = obj.data.bones
    points = np.array([tuple(bones[foot[0]].head_local)] + [tuple(bones[n].tail_local) for n in foot])
    # A Rigify-generated rig's deform foot has no heel: its ORG- twin's bones below (ORG-heel.02.L) are the sole too.
    twins = [bones[twin] for n in foot if n.startswith("DEF-") and (twin := "ORG-" + n[len("DEF-"):]) in bones]
    below = list(foot) + [d.name for n in foot for d in bones[n].children_recursive if d.name not in foot] + [
        d.name for twin in twins for d in twin.children_recursive]
    candidates = np.array([tuple(p) for n in dict.fromkeys(below) for p in (bones[n].head_local, bones[n].tail_local)])
    up = rig_upright(obj)[2]  # the armature's +Z, or a Y-up import's +Y
    heights = candidates @ up
    lowest = float(heights.min())
    hip = float(np.asarray(bones[chain[0]].head_local) @ up) - lowest
    sole = candidates[heights <= lowest + max(SOLE_HEIGHT * hip, 1e-6)]
    return chain, foot, points, sole


def detect(obj):
    """``find_legs`` on armature object ``obj`` (its rest pose, its world matrix, its IK constraints)."""
    return find_legs(bones_of(obj), matrix=[list(row) for row in obj.matrix_world], ik_chains=ik_chains_of(obj))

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
6. Legs are paired by mirrored names (``.L``/``.R``, ``_l``/``_r``, ``-L``, ``Left``/``Right``, ``L_``
   prefixes...) and, for names without a side, by mirrored position (x -> -x). Pairs are numbered front
   (+Y) to back; the side comes from the name, else from x (+X is the creature's left, as in
   ``creatures``).
"""

import re
from dataclasses import dataclass

import numpy as np

GROUND_TOLERANCE = 0.05  # share of the rig's height within which a point touches the ground
MAX_CHAIN = 5
MIN_CHAIN = 2
GIRDLE_WORDS = ("shoulder", "clavicle", "scapula", "collar", "pelvis", "hip")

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


def find_legs(bones, matrix=None, up=(0.0, 0.0, 1.0), *, tolerance=GROUND_TOLERANCE, max_chain=MAX_CHAIN):
    """Legs of a rig from ``bones``: ``(name, parent or None/'', head, tail)`` in armature space.

    ``matrix``: the object's 4x4 world matrix, ``up``: world up; they choose the rig's upright frame,
    in which heights, sides (+X left) and order (+Y forward) are measured. Returns a ``Detection``."""
    bones = [(str(n), p or None, np.asarray(h, dtype=np.float64), np.asarray(t, dtype=np.float64))
             for n, p, h, t in bones]
    if not bones:
        return Detection([], [], 0.0)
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
    ground = min(min(head_h.values()), min(tail_h.values()))
    top = max(max(head_h.values()), max(tail_h.values()))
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

    return Detection(_pair(legs, by_name, span, frame), skipped, ground)


def upright_frame(matrix=None, up=(0.0, 0.0, 1.0)):
    """3x3 rotation from armature space to the rig's upright frame (rows: left, forward, up).

    Up is the armature axis nearest to world ``up`` once the object's ``matrix`` is applied: an armature
    built Y-up and rotated 90 degrees (an FBX import) stands on its feet, and one tilted on a slope keeps
    its own up. Left and forward follow from the smallest turn that takes that axis to +Z."""
    m = np.eye(4) if matrix is None else np.asarray(matrix, dtype=np.float64)
    direction = np.linalg.solve(m[:3, :3], np.asarray(up, dtype=np.float64))
    axis = int(np.argmax(np.abs(direction)))
    u = np.zeros(3)
    u[axis] = np.sign(direction[axis]) or 1.0
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c > 1.0 - 1e-9:
        return np.eye(3)
    if c < -1.0 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])  # upside down: half a turn about X
    v = np.cross(u, z)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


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


def detect(obj):
    """``find_legs`` on armature object ``obj`` (its rest pose, its world matrix)."""
    return find_legs(bones_of(obj), matrix=[list(row) for row in obj.matrix_world])

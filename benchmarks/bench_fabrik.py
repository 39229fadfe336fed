"""FABRIK cost per solve: ``fabrik.solve`` (one numpy implementation for every batch size) against a plain
per-chain Python-float loop of the same algorithm (``loop_solve`` below, the peer), measured in the same run
on the same frames, without and with joint limits.

Scene: 3-bone legs (4 joints) around bodies walking at 1 m/s at 60 fps; every foot target swings
back and forth with its own phase, so roots and targets move a little every frame and each frame
starts from the previous frame's solution, as the walker does.

    python benchmarks/bench_fabrik.py
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from procedural_legs.core import fabrik  # noqa: E402
from procedural_legs.core.fabrik import (  # noqa: E402  (the peer shares the solver's input rules)
    _COINCIDENT,
    _COLLINEAR,
    _COLLINEAR_NUDGE,
    _LIMIT_SLACK,
    _MAX_MAGNITUDE,
    _MIN_LENGTH,
    FabrikResult,
    JointLimits,
    Status,
    _effective_limits,
    _inputs,
    _limit_violation_eff,
)

LEG_COUNTS = (6, 60, 600, 6000)
FRAMES = {6: 200, 60: 200, 600: 60, 6000: 12}
TIMED_RUNS = 3  # best of: the VM is shared, take the least disturbed run
BIAS = 0.02
DT = 1.0 / 60.0
SPEED = 1.0


def make_scene(legs: int, seed: int = 0):
    """Hips on a ring around bodies (6 legs per body), feet on the ground outside the hips."""
    rng = np.random.default_rng(seed)
    angle = np.arange(legs) * (2 * np.pi / 6) + rng.uniform(-0.1, 0.1, legs)
    outward = np.stack([np.cos(angle), np.sin(angle), np.zeros(legs)], axis=1)
    body = np.repeat(rng.uniform(-20, 20, (legs // 6 + 1, 3)) * [1, 1, 0], 6, axis=0)[:legs]
    hips = body + outward * 0.3 + [0.0, 0.0, 0.6]
    lengths = np.array([0.25, 0.45, 0.55]) * rng.uniform(0.9, 1.1, (legs, 1))
    feet = body + outward * 0.8
    # Rest pose: up and out to the knee, down to the ankle, down to the foot.
    knee = hips + outward * 0.2 + [0.0, 0.0, 0.15]
    ankle = knee + outward * 0.25 + [0.0, 0.0, -0.35]
    pose = np.stack([hips, knee, ankle, feet], axis=1)
    phase = rng.uniform(0, 2 * np.pi, legs)
    return pose, lengths, hips, feet, phase


def make_limits(pose, hips, feet):
    """Knee (joint 1) hinge about the axis across the leg's vertical plane, from the rest bend
    minus 0.1 rad to 2.6 rad; ankle (joint 2) cone of 1.5 rad."""
    legs = len(pose)
    outward = (feet - hips) * [1.0, 1.0, 0.0]
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    axis = np.cross(outward, [0.0, 0.0, 1.0])
    limits = fabrik.JointLimits.empty(legs, 4)
    seg = np.diff(pose, axis=1)
    unit = seg / np.linalg.norm(seg, axis=2, keepdims=True)
    normal = axis - unit[:, 0] * np.einsum("ij,ij->i", axis, unit[:, 0])[:, None]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    bend = np.arctan2(
        np.einsum("ij,ij->i", np.cross(unit[:, 0], unit[:, 1]), normal), np.einsum("ij,ij->i", unit[:, 0], unit[:, 1])
    )
    limits.kind[:, 1] = fabrik.LIMIT_HINGE
    limits.axis[:, 1] = axis
    limits.min_angle[:, 1] = np.minimum(0.0, bend) - 0.1
    limits.max_angle[:, 1] = 2.6
    limits.kind[:, 2] = fabrik.LIMIT_CONE
    limits.cone_angle[:, 2] = 1.5
    return limits


def frame_inputs(hips, feet, phase, frame: int):
    """Roots and targets at a frame: body translation plus a per-leg foot swing."""
    shift = np.array([SPEED * DT * frame, 0.0, 0.0])
    t = frame * DT * 2 * np.pi * 1.5 + phase
    swing = np.stack([0.12 * np.sin(t), np.zeros_like(t), 0.05 * np.maximum(np.sin(t + np.pi / 2), 0)], axis=1)
    return hips + shift, feet + shift + swing


def run(solvers: dict, legs: int, frames: int, with_limits: bool = False) -> dict:
    """{name: (seconds per solve, mean iterations)} for each solver in ``solvers`` (name -> fn).

    The solvers take turns frame by frame, each keeping its own pose, so a busy machine slows
    them alike; each one's time is the best of TIMED_RUNS passes over the frames."""
    pose0, lengths, hips, feet, phase = make_scene(legs)
    extra = {"bias": BIAS}
    if with_limits:
        extra["limits"] = make_limits(pose0, hips, feet)
    inputs = [frame_inputs(hips, feet, phase, f) for f in range(frames + 1)]
    best = dict.fromkeys(solvers, np.inf)
    iterations = {}
    for _ in range(TIMED_RUNS):
        poses = {name: fn(pose0, lengths, *inputs[0], **extra).positions for name, fn in solvers.items()}  # settle
        spent = dict.fromkeys(solvers, 0.0)
        iterations = {name: [] for name in solvers}
        for roots, targets in inputs[1:]:
            for name, fn in solvers.items():
                start = time.perf_counter()
                result = fn(poses[name], lengths, roots, targets, **extra)
                spent[name] += time.perf_counter() - start
                poses[name] = result.positions
                iterations[name].append(result.iterations.mean())
        for name in solvers:
            best[name] = min(best[name], spent[name] / frames)
    return {name: (best[name], float(np.mean(iterations[name]))) for name in solvers}


def main(leg_counts=LEG_COUNTS) -> list[dict]:
    """One row per leg count: ``solve_ms`` fabrik.solve, ``loop_ms`` the per-chain loop peer, both
    without limits and (``limits_*``) with a knee hinge and an ankle cone on every leg."""
    rows = []
    for legs in leg_counts:
        frames = FRAMES.get(legs, 20)
        peers = {"solve": fabrik.solve, "loop": loop_solve}
        plain = run(peers, legs, frames)
        limited = run(peers, legs, max(3, frames // 4), with_limits=True)
        rows.append(
            {
                "legs": legs,
                "solve_ms": plain["solve"][0] * 1e3,
                "loop_ms": plain["loop"][0] * 1e3,
                "speedup": plain["loop"][0] / plain["solve"][0],
                "mean_iterations": plain["solve"][1],
                "loop_mean_iterations": plain["loop"][1],
                "limits_ms": limited["solve"][0] * 1e3,
                "limits_loop_ms": limited["loop"][0] * 1e3,
                "limits_speedup": limited["loop"][0] / limited["solve"][0],
                "limits_mean_iterations": limited["solve"][1],
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    lines = [
        "| legs | fabrik.solve ms/solve | per-chain loop ms/solve | speed-up | mean iterations "
        "| with limits: fabrik.solve ms | per-chain loop ms | speed-up | mean iterations |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['legs']} | {r['solve_ms']:.3f} | {r['loop_ms']:.3f} | {r['speedup']:.2f}x "
            f"| {r['mean_iterations']:.2f} | {r['limits_ms']:.3f} | {r['limits_loop_ms']:.3f} "
            f"| {r['limits_speedup']:.2f}x | {r['limits_mean_iterations']:.2f} |"
        )
    lines.append(
        "\nper-chain loop = the same algorithm in Python floats, one chain at a time (the peer in "
        "benchmarks/bench_fabrik.py); with limits = a knee hinge + ankle cone on every leg."
    )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# The peer: a plain per-chain loop
# --------------------------------------------------------------------------------------------


def loop_solve(
    positions,
    lengths,
    roots,
    targets,
    *,
    joint_counts=None,
    up=None,
    bias=0.0,
    pole=None,
    limits: JointLimits | None = None,
    tolerance: float = 1e-4,
    max_iterations: int = 16,
    stall_tolerance: float = 1e-7,
) -> FabrikResult:
    """The peer: ``fabrik.solve``'s algorithm written as a plain loop over chains in Python floats, same
    arguments and results (to rounding), the way one would write FABRIK without numpy. It was the
    package's per-chain reference until one implementation replaced its three copies; it lives here only
    to be measured against (the tests check the solver's behaviour, not its agreement with this)."""
    args = _inputs(
        positions, lengths, roots, targets, joint_counts, up, bias, pole, max_iterations, tolerance, stall_tolerance
    )
    return _solve_per_chain(*args, limits, float(tolerance), int(max_iterations), float(stall_tolerance))


def _solve_per_chain(
    P, lengths, roots, targets, counts, up, bias, pole, limits, tolerance, max_iterations, stall_tolerance
) -> FabrikResult:
    L, J = P.shape[:2]
    chain_limits = [None] * L
    if limits is not None:
        full_counts = np.full(L, J) if counts is None else counts
        lim = _effective_limits(limits, L, J, full_counts)
        is_hinge, is_cone, axis, lo, hi, cone, usable = lim
        with np.errstate(all="ignore"):
            obeyed = _limit_violation_eff(P, *lim[:6]) <= _LIMIT_SLACK
        straight_ok = (~is_hinge | ((lo <= 0) & (hi >= 0))).all(axis=1)
        for l in range(L):
            n = int(full_counts[l])
            chain_limits[l] = _ChainLimits(
                is_hinge[l, :n].tolist(),
                is_cone[l, :n].tolist(),
                axis[l, :n].tolist(),
                lo[l, :n].tolist(),
                hi[l, :n].tolist(),
                cone[l, :n].tolist(),
                bool(usable[l]),
                bool(obeyed[l]),
                bool(straight_ok[l]),
            )
    lengths = lengths.tolist()
    roots = roots.tolist()
    targets = targets.tolist()
    bias = bias.tolist()
    ups = [[0.0, 0.0, 1.0]] * L if up is None else up.tolist()
    poles = [None] * L if pole is None else pole.tolist()
    counts = [J] * L if counts is None else counts.tolist()
    pose = P.tolist()
    out = np.empty((L, J, 3))
    iterations = np.zeros(L, np.int32)
    distance = np.empty(L)
    status = np.empty(L, np.int8)
    for l in range(L):
        n = counts[l]
        chain, its, st = _solve_chain(
            pose[l][:n],
            lengths[l][: n - 1],
            roots[l],
            targets[l],
            ups[l],
            bias[l],
            poles[l],
            tolerance,
            max_iterations,
            stall_tolerance,
            chain_limits[l],
        )
        chain = chain + [chain[-1]] * (J - n)
        out[l] = chain
        iterations[l] = its
        status[l] = st
        t = targets[l]
        if _ok(t):
            distance[l] = math.hypot(chain[-1][0] - t[0], chain[-1][1] - t[1], chain[-1][2] - t[2])
        else:
            distance[l] = math.inf
    return FabrikResult(positions=out, iterations=iterations, distance=distance, status=status)



def _dist(a, b) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def _ok(values) -> bool:
    return all(abs(x) <= _MAX_MAGNITUDE for x in values)


def _perp_scalar(v, preferences):
    for p in preferences:
        if p is None:
            continue
        k = p[0] * v[0] + p[1] * v[1] + p[2] * v[2]
        q = [p[0] - k * v[0], p[1] - k * v[1], p[2] - k * v[2]]
        nq = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2)
        if nq > 1e-6 * max(math.sqrt(p[0] ** 2 + p[1] ** 2 + p[2] ** 2), 1e-300):
            return [q[0] / nq, q[1] / nq, q[2] / nq]
    h = [1.0, 0.0, 0.0] if abs(v[0]) < 0.9 else [0.0, 1.0, 0.0]
    c = [v[1] * h[2] - v[2] * h[1], v[2] * h[0] - v[0] * h[2], v[0] * h[1] - v[1] * h[0]]
    nc = math.sqrt(c[0] ** 2 + c[1] ** 2 + c[2] ** 2)
    return [c[0] / nc, c[1] / nc, c[2] / nc]


def _solve_chain(pos, lens, root, target, up, bias, pole, tol, max_iterations, stall, limits=None):
    """One chain: returns (joint list, iterations, status). ``limits``: a _ChainLimits or None."""
    n = len(pos)
    sqrt = math.sqrt
    up_len = sqrt(up[0] ** 2 + up[1] ** 2 + up[2] ** 2) if _ok(up) else 0.0
    up_ok = 1e-12 < up_len <= _MAX_MAGNITUDE
    up = [c / up_len for c in up] if up_ok else [0.0, 0.0, 1.0]
    pose_ok = all(_ok(p) for p in pos)
    lens_ok = all(_MIN_LENGTH < x <= _MAX_MAGNITUDE for x in lens)
    total = sum(lens) if lens_ok else 0.0
    lens_ok = lens_ok and all(x > _COINCIDENT * total for x in lens)
    valid = _ok(root) and _ok(target) and pose_ok and lens_ok and up_ok and abs(bias) <= _MAX_MAGNITUDE
    valid = valid and (limits is None or limits.usable)
    if valid:
        seg_in = [_dist(pos[i], pos[i + 1]) for i in range(n - 1)]
        reach = _dist(root, target)
        valid = all(s > _COINCIDENT * x for s, x in zip(seg_in, lens, strict=True))
        valid = valid and reach > _COINCIDENT * total
    if not valid:
        if pose_ok:
            return [list(p) for p in pos], 0, Status.DEGENERATE
        base = list(root) if _ok(root) else [0.0, 0.0, 0.0]
        chain, along = [base], 0.0
        for x in lens:
            along += x if 0 < x <= _MAX_MAGNITUDE else 0.0
            chain.append([base[0] + up[0] * along, base[1] + up[1] * along, base[2] + up[2] * along])
        return chain, 0, Status.DEGENERATE

    has_hinge = limits is not None and any(limits.hinge)
    if (
        bias == 0
        and list(pos[0]) == list(root)
        and _dist(pos[-1], target) <= tol
        and all(abs(s - x) <= 1e-9 * x for s, x in zip(seg_in, lens, strict=True))
        and (limits is None or limits.obeyed)
    ):
        chain = [list(p) for p in pos]
        return (chain if has_hinge else _pole_scalar(chain, pole)), 0, Status.SOLVED

    line = [(target[k] - root[k]) / reach for k in range(3)]
    unreachable = reach >= total
    if unreachable and (limits is None or limits.straight_ok):
        chain, along = [list(root)], 0.0
        for x in lens:
            along += x
            chain.append([root[k] + line[k] * along for k in range(3)])
        return chain, 0, Status.UNREACHABLE

    A = [list(root)] + [[p[k] + bias * up[k] for k in range(3)] for p in pos[1:]]
    toward_pole = [pole[k] - root[k] for k in range(3)] if pole is not None and _ok(pole) else None
    hinge_side = limits.bend_side(line) if limits is not None else None
    hint = _perp_scalar(line, [hinge_side, toward_pole, up])
    if n > 2:
        lean, far = [0.0, 0.0, 0.0], 0.0
        for p in A[1:-1]:
            v = [p[k] - root[k] for k in range(3)]
            a = v[0] * line[0] + v[1] * line[1] + v[2] * line[2]
            q = [v[k] - a * line[k] for k in range(3)]
            far = max(far, sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2))
            lean = [lean[k] + q[k] for k in range(3)]
        if far <= _COLLINEAR * total:
            lean_len = sqrt(lean[0] ** 2 + lean[1] ** 2 + lean[2] ** 2)
            side = _perp_scalar(line, [lean if lean_len > 1e-9 * total else None, hint])
            push = _COLLINEAR_NUDGE * total
            for p in A[1:-1]:
                for k in range(3):
                    p[k] += side[k] * push
    if limits is not None:
        limits.read_references(pos)
        if reach < total * (1 - 1e-9):
            limits.prebend(A, lens)

    def unit_toward(anchor, toward):
        dx, dy, dz = toward[0] - anchor[0], toward[1] - anchor[1], toward[2] - anchor[2]
        d2 = dx * dx + dy * dy + dz * dz
        if not d2 > 1e-200:
            return hint
        s = 1.0 / sqrt(d2)
        return [dx * s, dy * s, dz * s]

    def place(anchor, toward, length):
        dx, dy, dz = toward[0] - anchor[0], toward[1] - anchor[1], toward[2] - anchor[2]
        d2 = dx * dx + dy * dy + dz * dz
        if not d2 > 1e-200:
            dx, dy, dz, d2 = hint[0], hint[1], hint[2], 1.0
        s = length / sqrt(d2)
        return [anchor[0] + dx * s, anchor[1] + dy * s, anchor[2] + dz * s]

    limited = [False] * n if limits is None else [h or c for h, c in zip(limits.hinge, limits.cone, strict=True)]
    prev = math.inf  # the start pose is no valid chain: the first iterate is compared with nothing
    for it in range(max_iterations):
        B = [None] * n
        B[-1] = list(target)
        for i in range(n - 2, 0, -1):
            k = i + 1
            if k <= n - 2 and limited[k]:
                child = [(B[k + 1][c] - B[k][c]) / lens[k] for c in range(3)]
                u = unit_toward(B[k], A[i])
                parent = limits.constrain(k, child, [-u[0], -u[1], -u[2]], False, hint)
                B[i] = [B[k][c] - parent[c] * lens[i] for c in range(3)]
            else:
                B[i] = place(B[i + 1], A[i], lens[i])
        B[0] = list(root)
        for i in range(n - 1):
            if i >= 1 and limited[i]:
                parent = [(B[i][c] - B[i - 1][c]) / lens[i - 1] for c in range(3)]
                child = limits.constrain(i, parent, unit_toward(B[i], B[i + 1]), True, hint)
                B[i + 1] = [B[i][c] + child[c] * lens[i] for c in range(3)]
            else:
                B[i + 1] = place(B[i], B[i + 1], lens[i])
        dist = _dist(B[-1], target)
        improvement = prev - dist
        if dist <= tol or not improvement >= stall or it == max_iterations - 1:
            back = dist > prev
            best, best_dist = (A, prev) if back else (B, dist)
            if unreachable:
                st = Status.UNREACHABLE
            elif best_dist <= tol:
                st = Status.SOLVED
            elif not improvement >= stall:
                st = Status.STALLED
            else:
                st = Status.MAX_ITERATIONS
            return (best if has_hinge else _pole_scalar(best, pole)), it + 1, st
        A, prev = B, dist
    raise AssertionError("unreachable")


def _v_dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _v_cross(a, b) -> list:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _v_unit_or_zero(v) -> list:
    n = math.sqrt(_v_dot(v, v))
    return [c / n for c in v] if n > 0 else [0.0, 0.0, 0.0]


class _ChainLimits:
    """One chain's joint limits in Python floats, for the per-chain path; the same rules as
    _Limits and the helpers around it (see there for the why)."""

    def __init__(self, hinge, cone, axis, lo, hi, cone_angle, usable, obeyed, straight_ok):
        self.hinge = hinge
        self.cone = cone
        self.axis = axis
        self.lo = lo
        self.hi = hi
        self.cos_cone = [math.cos(c) for c in cone_angle]
        self.sin_cone = [math.sin(c) for c in cone_angle]
        self.usable = usable  # limit data fit to use
        self.obeyed = obeyed  # the input pose obeys the limits (fast path allowed)
        self.straight_ok = straight_ok  # the straight pose obeys the hinges
        self.theta = [0.0] * len(hinge)

    def bend_side(self, line):
        """Side the first hinge bends its knee to (see _hinge_bend_side), or None."""
        if not any(self.hinge):
            return None
        j = self.hinge.index(True)
        mid = 0.5 * (self.lo[j] + self.hi[j])
        sign = (mid > 0) - (mid < 0)
        return [sign * c for c in _v_cross(line, self.axis[j])]

    def read_references(self, pos):
        """Hinge angles of the previous pose, brought into range (see _hinge_references)."""
        n = len(pos)
        for j in range(n):
            theta = 0.0
            if 1 <= j <= n - 2:
                parent = _v_unit_or_zero([pos[j][c] - pos[j - 1][c] for c in range(3)])
                child = _v_unit_or_zero([pos[j + 1][c] - pos[j][c] for c in range(3)])
                normal = _perp_scalar(parent, [self.axis[j]])
                theta = math.atan2(_v_dot(_v_cross(parent, child), normal), _v_dot(parent, child))
            lo, hi = self.lo[j], self.hi[j]
            if not lo <= theta <= hi:
                to_lo = abs((theta - lo + math.pi) % (2 * math.pi) - math.pi)
                to_hi = abs((theta - hi + math.pi) % (2 * math.pi) - math.pi)
                theta = lo if to_lo <= to_hi else hi
            self.theta[j] = theta

    def prebend(self, start, lens):
        """Turn hinges resting on a range end a little into the range (see
        _prebend_straight_hinges). In place on the start pose."""
        for k in range(1, len(start) - 1):
            lo, hi, theta = self.lo[k], self.hi[k], self.theta[k]
            span = hi - lo
            near_lo = theta - lo <= 1e-6
            if not (self.hinge[k] and span > 1e-6 and (near_lo or hi - theta <= 1e-6)):
                continue
            step = min(0.1, 0.25 * span)
            goal = lo + step if near_lo else hi - step
            parent = _v_unit_or_zero([start[k][c] - start[k - 1][c] for c in range(3)])
            normal = _perp_scalar(parent, [self.axis[k]])
            cos, sin = math.cos(goal), math.sin(goal)
            side = _v_cross(normal, parent)
            along = _v_dot(normal, parent)
            child = [parent[c] * cos + side[c] * sin + normal[c] * along * (1 - cos) for c in range(3)]
            shift = [start[k][c] + child[c] * lens[k] - start[k + 1][c] for c in range(3)]
            for j in range(k + 1, len(start)):
                start[j] = [start[j][c] + shift[c] for c in range(3)]
            self.theta[k] = goal

    def constrain(self, k, fixed, free, free_is_child, hint):
        """Same projection as _Limits.constrain for one chain."""
        if self.hinge[k]:
            normal = _perp_scalar(fixed, [self.axis[k]])
            side = _v_cross(normal, fixed)
            phi = math.atan2(_v_dot(free, side), _v_dot(free, fixed))
            theta = phi if free_is_child else -phi
            ref = self.theta[k]
            theta = ref + ((theta - ref + math.pi) % (2 * math.pi) - math.pi)
            theta = min(max(theta, self.lo[k]), self.hi[k])
            self.theta[k] = theta
            rot = theta if free_is_child else -theta
            cos, sin = math.cos(rot), math.sin(rot)
            return [fixed[c] * cos + side[c] * sin for c in range(3)]
        if self.cone[k]:
            c = _v_dot(fixed, free)
            if c < self.cos_cone[k]:
                side = [free[i] - fixed[i] * c for i in range(3)]
                side_len = math.sqrt(_v_dot(side, side))
                side = [x / side_len for x in side] if side_len > 1e-9 else _perp_scalar(fixed, [hint])
                return [fixed[i] * self.cos_cone[k] + side[i] * self.sin_cone[k] for i in range(3)]
        return free


def _pole_scalar(chain, pole):
    """Same rigid turn about root->tip as _apply_pole."""
    n = len(chain)
    if pole is None or not _ok(pole) or n < 3:
        return chain
    root, tip = chain[0], chain[-1]
    axis = [tip[k] - root[k] for k in range(3)]
    axis_len = math.sqrt(sum(c * c for c in axis))
    if not axis_len > 0:
        return chain
    a = [c / axis_len for c in axis]

    def across(p):
        v = [p[k] - root[k] for k in range(3)]
        t = sum(v[k] * a[k] for k in range(3))
        return [v[k] - t * a[k] for k in range(3)]

    bend = [sum(c) for c in zip(*[across(p) for p in chain[1:-1]], strict=True)]
    to_pole = across(pole)
    cross = [
        bend[1] * to_pole[2] - bend[2] * to_pole[1],
        bend[2] * to_pole[0] - bend[0] * to_pole[2],
        bend[0] * to_pole[1] - bend[1] * to_pole[0],
    ]
    sin_part = sum(cross[k] * a[k] for k in range(3))
    cos_part = sum(bend[k] * to_pole[k] for k in range(3))
    scale = math.sqrt(sum(c * c for c in bend)) * math.sqrt(sum(c * c for c in to_pole))
    if not scale > 1e-12 * axis_len**2:
        return chain
    angle = math.atan2(sin_part, cos_part)
    c, s = math.cos(angle), math.sin(angle)
    out = [chain[0]]
    for p in chain[1:-1]:
        v = [p[k] - root[k] for k in range(3)]
        axv = [a[1] * v[2] - a[2] * v[1], a[2] * v[0] - a[0] * v[2], a[0] * v[1] - a[1] * v[0]]
        av = sum(a[k] * v[k] for k in range(3))
        out.append([root[k] + v[k] * c + axv[k] * s + a[k] * av * (1 - c) for k in range(3)])
    out.append(chain[-1])
    return out


if __name__ == "__main__":
    print(table(main()))

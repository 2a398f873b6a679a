"""The rotor momentum correction's per-tick arithmetic, compiled once into straight-line Python.

Why compiled: the correction (plant/world.py, "Rotor momentum correction") is ~16 small terms
a tick over a table fixed when the World is built, so compile_update() writes one function
with every constant inlined and each axis column computed once, also where several links share
it (World._rotor_setup says which). Measured: the loop over the table 21 us a read, the
compiled function 20 us, 14-17 us with the shared columns: the float operations themselves are
most of the cost, not the loop. reference_update() is the plain loop, kept for the test that
checks both give the same numbers.

Why joint torques: the filtered torques are reaction torques on parent links (world frame).
Applying each with pb.applyExternalTorque cost ~1.2 us a call, 11 calls a tick. A pure torque
T on link L is, in the multibody's generalized forces, T on the floating base's angular part
plus u_j . T on every revolute joint j from the base to L (u_j its axis in the world: the
Jacobian of L's angular velocity is [I, u_j ...]), so all of them together are one base torque
(the sum) and, per joint, u_j . (sum of the torques on the links at and below its child): the
same generalized force, one call instead of 11, the joint parts added to the motor torques.
It holds with the axes of the frames the next step applies them in: World.read asks PyBullet
for fresh link frames (computeForwardKinematics=1; its cached ones are one tick old).
"""
from __future__ import annotations

from typing import Callable, Sequence

# A term: (slot of its link's state in getLinkStates' answer (its rate), slot of the link whose
# frame gives its axis (the link or an ancestor with the same column, World._rotor_setup), axis
# column 0/1/2, armature kg m^2, act_idx position of its joint or -1, signed J_r N (kg m^2),
# index of its parent in `parents`)
Term = tuple[int, int, int, float, int, float, int]
# A projection: (act_idx position, slot of the link whose frame gives the joint's axis, axis
# column, axis sign, parent index if the child link is itself a parent else -1, projections
# whose sums add in)
Projection = tuple[int, int, int, float, int, tuple[int, ...]]

_COLS = (
    ("1.0 - 2.0 * (y * y + z * z)", "2.0 * (x * y + w * z)", "2.0 * (x * z - w * y)"),
    ("2.0 * (x * y - w * z)", "1.0 - 2.0 * (x * x + z * z)", "2.0 * (y * z + w * x)"),
    ("2.0 * (x * z + w * y)", "2.0 * (y * z - w * x)", "1.0 - 2.0 * (x * x + y * y)"),
)


def compile_update(terms: Sequence[Term], n_parents: int, projections: Sequence[Projection],
                   base_parent: int, base_children: Sequence[int], dt_s: float, beta: float) -> Callable:
    """Build update(states, qd, ks, F, Q, B, first) -> bool.

    states: pb.getLinkStates(..., computeLinkVelocity=1) answer; qd: simulated joint rates
    (act_idx order, rad/s); ks: each term's momentum at the last read over dt (N m, updated); F: 3 floats per
    parent, the low-pass-filtered reaction torque (N m, world, updated); Q: joint torques (N m,
    act_idx order) of the projections, written; B: the base torque (3 floats, world), written.
    first: no previous read (no rate yet): ks set, F, Q and B zeroed, returns False. Projections
    must come deepest first (each after those it adds in); base_parent: index of the base in
    the parents or -1; base_children: projections whose joints hang on the base.
    """
    inv, b = 1.0 / dt_s, float(beta)
    body: list[str] = []
    have: dict[int, set[int]] = {}          # slot -> axis columns already computed
    loaded = [-1]                           # the slot whose quaternion x, y, z, w holds

    def axis(slot: int, col: int) -> str:
        if col not in have.setdefault(slot, set()):
            if loaded[0] != slot:
                body.append(f"x, y, z, w = states[{slot}][1]")
                loaded[0] = slot
            cx, cy, cz = _COLS[col]
            body.append(f"u{slot}_{col}x, u{slot}_{col}y, u{slot}_{col}z = {cx}, {cy}, {cz}")
            have[slot].add(col)
        return f"u{slot}_{col}"

    nk = len(terms)
    if nk:
        body.append(", ".join(f"k{i}" for i in range(nk)) + ", = ks")
    started: set[int] = set()
    rate_slot = -1
    for i, (slot, aslot, col, arm, pos, real, parent) in enumerate(terms):
        if slot != rate_slot:
            body.append(f"wx, wy, wz = states[{slot}][7]")
            rate_slot = slot
        u = axis(aslot, col)
        # the momentum over dt (k / dt), so that its rate is a difference
        k = f"{float(arm) * inv!r} * (wx * {u}x + wy * {u}y + wz * {u}z)"
        if pos >= 0:
            k += f" - {float(real) * inv!r} * qd[{pos}]"
        op = "+=" if parent in started else "="
        started.add(parent)
        body += [f"n{i} = {k}", f"d = n{i} - k{i}",
                 f"a{parent}x {op} d * {u}x", f"a{parent}y {op} d * {u}y", f"a{parent}z {op} d * {u}z"]
    for p in range(n_parents):
        if p not in started:
            body.append(f"a{p}x = a{p}y = a{p}z = 0.0")
    if nk:
        body.append("ks[:] = (" + ", ".join(f"n{i}" for i in range(nk)) + ",)")
    zero = [f"F[:] = {[0.0] * (3 * n_parents)!r}"] + [f"Q[{pr[0]}] = 0.0" for pr in projections]
    body += ["if first:", *("    " + s for s in zero + ["B[0] = B[1] = B[2] = 0.0", "return False"])]
    names = [f"f{p}{c}" for p in range(n_parents) for c in "xyz"]
    if names:
        body.append(", ".join(f"F{j}" for j in range(len(names))) + ", = F")
    for j, name in enumerate(names):
        body.append(f"{name} = F{j} + {b!r} * (a{name[1:]} - F{j})")
    if names:
        body.append("F[:] = (" + ", ".join(names) + ",)")

    def sums(own: int, children: Sequence[int]) -> tuple[str, str, str]:
        parts = [[f"f{own}{a}"] if own >= 0 else [] for a in "xyz"]
        for ch in children:
            for c, a in enumerate("xyz"):
                parts[c].append(f"s{ch}{a}")
        return tuple(" + ".join(p) if p else "0.0" for p in parts)

    for n, (pos, slot, col, sign, own, children) in enumerate(projections):
        sx, sy, sz = sums(own, children)
        u = axis(slot, col)
        body += [f"s{n}x, s{n}y, s{n}z = {sx}, {sy}, {sz}",
                 f"Q[{pos}] = {'-' if sign < 0 else ''}({u}x * s{n}x + {u}y * s{n}y + {u}z * s{n}z)"]
    bx, by, bz = sums(base_parent, base_children)
    body += [f"B[0], B[1], B[2] = {bx}, {by}, {bz}", "return True"]
    src = "def update(states, qd, ks, F, Q, B, first):\n" + "".join(f"    {s}\n" for s in body)
    scope: dict = {}
    exec(compile(src, "<plant.rotor update>", "exec"), scope)   # noqa: S102 (our own table, no input)
    fn = scope["update"]
    fn.source = src
    return fn


def reference_update(terms: Sequence[Term], n_parents: int, projections: Sequence[Projection],
                     base_parent: int, base_children: Sequence[int], dt_s: float, beta: float,
                     states, qd, ks, F, Q, B, first) -> bool:
    """compile_update()'s function as a plain loop over the tables (for the test)."""
    inv = 1.0 / dt_s
    acc = [[0.0, 0.0, 0.0] for _ in range(n_parents)]

    def column(slot: int, col: int) -> tuple[float, float, float]:
        x, y, z, w = states[slot][1]          # a column of R(q), as _COLS
        if col == 0:
            return 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)
        if col == 1:
            return 2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)
        return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)

    for i, (slot, aslot, col, arm, pos, real, parent) in enumerate(terms):
        ux, uy, uz = column(aslot, col)
        wx, wy, wz = states[slot][7]
        k = arm * inv * (wx * ux + wy * uy + wz * uz)       # the momentum over dt
        if pos >= 0:
            k -= real * inv * qd[pos]
        d = k - ks[i]
        ks[i] = k
        a = acc[parent]
        a[0] += d * ux
        a[1] += d * uy
        a[2] += d * uz
    if first:
        F[:] = [0.0] * len(F)
        for pr in projections:
            Q[pr[0]] = 0.0
        B[:] = [0.0, 0.0, 0.0]
        return False
    for p in range(n_parents):
        for c in range(3):
            F[3 * p + c] += beta * (acc[p][c] - F[3 * p + c])
    sub: list[list[float]] = []
    for pos, slot, col, sign, own, children in projections:
        s = [F[3 * own + c] if own >= 0 else 0.0 for c in range(3)]
        for ch in children:
            s = [s[c] + sub[ch][c] for c in range(3)]
        sub.append(s)
        u = column(slot, col)
        Q[pos] = sign * (u[0] * s[0] + u[1] * s[1] + u[2] * s[2])
    s = [F[3 * base_parent + c] if base_parent >= 0 else 0.0 for c in range(3)]
    for ch in base_children:
        s = [s[c] + sub[ch][c] for c in range(3)]
    B[:] = s
    return True

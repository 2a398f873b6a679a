"""Real roots of a cubic by Cardano's formula, as the PC104 solves the ZMP compensation equation.

Written out (not numpy.roots) because the firmware solves one cubic per axis every 1 ms and the
paper names Cardano's method: depressed cubic t^3 + p t + q = 0, the trigonometric form when the
discriminant says three real roots, the stable one-real-root form otherwise, and the degenerate
leading coefficients (quadratic, linear) handled explicitly. Every root is polished by two Newton
steps on the original polynomial, which repairs the precision lost in the shift b/(3a) when the
leading coefficient is small.
"""
from __future__ import annotations

import math

import numpy as np

#: |a| below this fraction of the largest coefficient makes the cubic a quadratic (the dropped
#: root is then larger than 1/DEGENERATE_REL times the others, far outside any servo range).
DEGENERATE_REL: float = 1e-12


def _polish(coeffs: tuple[float, ...], x: float, steps: int = 2) -> float:
    """Newton steps on sum(coeffs[i] * x**(n-i)); keeps x if a step would not improve it."""
    if len(coeffs) == 4:
        return _polish3(coeffs[0], coeffs[1], coeffs[2], coeffs[3], x, steps)
    for _ in range(steps):
        f = 0.0
        df = 0.0
        for c in coeffs:
            df = df * x + f
            f = f * x + c
        if df == 0.0 or not math.isfinite(f / df):
            break
        x_new = x - f / df
        # accept only if the residual does not grow (guards double roots, where Newton is slow)
        f_new = 0.0
        for c in coeffs:
            f_new = f_new * x_new + c
        if abs(f_new) > abs(f):
            break
        x = x_new
    return x


def _polish3(a: float, b: float, c: float, d: float, x: float, steps: int) -> float:
    """_polish unrolled for a cubic (this is the hot path of the 1 ms loop)."""
    f = ((a * x + b) * x + c) * x + d
    for _ in range(steps):
        if f == 0.0:
            break
        df = (3.0 * a * x + 2.0 * b) * x + c
        if df == 0.0:
            break
        x_new = x - f / df
        f_new = ((a * x_new + b) * x_new + c) * x_new + d
        if not abs(f_new) <= abs(f):  # also rejects nan
            break
        x, f = x_new, f_new
    return x


def solve_quadratic(b: float, c: float, d: float) -> list[float]:
    """Real roots of b x^2 + c x + d = 0 (numerically stable form); linear when b is ~0."""
    scale = max(abs(b), abs(c), abs(d))
    if scale == 0.0:
        return []  # 0 = 0: every x is a root; report none, callers treat it as "no information"
    if abs(b) <= DEGENERATE_REL * scale:
        if abs(c) <= DEGENERATE_REL * scale:
            return []
        return [-d / c]
    disc = c * c - 4.0 * b * d
    if disc == 0.0:
        return [-c / (2.0 * b)]
    if disc < 0.0:
        # tolerate a tiny negative discriminant from rounding: a double root
        if disc > -1e-14 * (c * c + abs(4.0 * b * d)):
            return [-c / (2.0 * b)]
        return []
    sq = math.sqrt(disc)
    qq = -0.5 * (c + math.copysign(sq, c))
    roots = [qq / b]
    if qq != 0.0:
        roots.append(d / qq)
    else:
        roots.append(0.0)
    return roots


def solve_cubic(a: float, b: float, c: float, d: float) -> np.ndarray:
    """All real roots of a x^3 + b x^2 + c x + d = 0, sorted ascending (repeated roots once each).

    Degenerate cases: a ~ 0 (relative to the other coefficients) -> quadratic, and then linear.
    """
    return np.asarray(real_roots(a, b, c, d), dtype=float)


def real_roots(a: float, b: float, c: float, d: float) -> list[float]:
    """solve_cubic as a plain sorted list (no numpy)."""
    polished = sorted(_roots(float(a), float(b), float(c), float(d)))
    unique: list[float] = []
    for x in polished:
        if not unique or abs(x - unique[-1]) > 1e-12 * max(1.0, abs(x)):
            unique.append(x)
    return unique


def _roots(a: float, b: float, c: float, d: float) -> list[float]:
    """Real roots, polished, unsorted, possibly repeated: the hot path (twice per 1 ms period)."""
    if not math.isfinite(a + b + c + d) and not all(math.isfinite(v) for v in (a, b, c, d)):
        raise ValueError(f"cubic coefficients must be finite, got {(a, b, c, d)}")
    scale = max(abs(a), abs(b), abs(c), abs(d))
    if scale == 0.0:
        return []
    if abs(a) <= DEGENERATE_REL * scale:
        return [_polish((b, c, d), x) for x in solve_quadratic(b, c, d)]
    # normalise: x^3 + B x^2 + C x + D, then depress: x = t - B/3, t^3 + p t + q = 0
    B, C, D = b / a, c / a, d / a
    shift = B / 3.0
    p = C - B * B / 3.0
    q = 2.0 * B * B * B / 27.0 - B * C / 3.0 + D
    half_q = 0.5 * q
    third_p = p / 3.0
    disc = half_q * half_q + third_p * third_p * third_p
    # relative size of the discriminant, to call near-zero values a repeated root
    disc_scale = half_q * half_q + abs(third_p) ** 3
    if disc_scale == 0.0:
        t_big = 0.0  # triple root
    elif abs(disc) <= 1e-14 * disc_scale:
        # double root (and a simple one): t = 3q/p (simple), -3q/(2p) (double)
        t_big = 0.0 if p == 0.0 else 3.0 * q / p
        if p != 0.0 and abs(-1.5 * q / p - shift) > abs(t_big - shift):
            t_big = -1.5 * q / p
    elif disc > 0.0:
        # one real root; u^3 chosen with the sign that avoids cancellation
        u3 = -half_q - math.copysign(math.sqrt(disc), half_q)
        u = math.copysign(abs(u3) ** (1.0 / 3.0), u3)
        t_big = u - third_p / u if u != 0.0 else 0.0
    else:
        # three distinct real roots (p < 0): trigonometric (Viete) form; keep the largest |x|
        r = 2.0 * math.sqrt(-third_p)
        arg = max(-1.0, min(1.0, 3.0 * q / (p * r)))  # = (3q/2p) sqrt(-3/p)
        phi = math.acos(arg) / 3.0
        t_big = r * math.cos(phi)
        x_big = abs(t_big - shift)
        for k in (1, 2):
            t = r * math.cos(phi - 2.0 * math.pi * k / 3.0)
            if abs(t - shift) > x_big:
                t_big, x_big = t, abs(t - shift)
    # Deflate by the largest root, from the constant end (backward deflation is the stable
    # direction for the largest root): the other two come from a quadratic, which keeps them
    # exact even when the shift B/3 is huge (a ~ 0). One Newton step more on the cubic each.
    big = _polish3(a, b, c, d, t_big - shift, 2)
    if big == 0.0:
        rest = solve_quadratic(a, b, c)
    else:
        q0 = -d / big
        rest = solve_quadratic(a, (q0 - c) / big, q0)
    return [big] + [_polish3(a, b, c, d, x, 1) for x in rest]


def least_magnitude_real_root(a: float, b: float, c: float, d: float) -> float | None:
    """The real root of least |x| of a x^3 + b x^2 + c x + d = 0, or None if there is none.

    The 1 ms path (twice per period): min(_roots(...), key=abs), first of equals, with the
    one-real-root / three-real-root branches of _roots and its Newton polishing written inline
    (same operations in the same order, so the same bits; tested against _roots)."""
    a, b, c, d = float(a), float(b), float(c), float(d)
    if not math.isfinite(a + b + c + d) and not all(math.isfinite(v) for v in (a, b, c, d)):
        raise ValueError(f"cubic coefficients must be finite, got {(a, b, c, d)}")
    aa, ab, ac, ad = abs(a), abs(b), abs(c), abs(d)
    scale = max(aa, ab, ac, ad)
    if scale == 0.0 or aa <= DEGENERATE_REL * scale:
        return _least(_roots(a, b, c, d))
    B, C, D = b / a, c / a, d / a
    shift = B / 3.0
    p = C - B * B / 3.0
    q = 2.0 * B * B * B / 27.0 - B * C / 3.0 + D
    half_q = 0.5 * q
    third_p = p / 3.0
    disc = half_q * half_q + third_p * third_p * third_p
    disc_scale = half_q * half_q + abs(third_p) ** 3
    if disc_scale == 0.0 or abs(disc) <= 1e-14 * disc_scale:
        return _least(_roots(a, b, c, d))      # repeated roots: rare, the general code
    if disc > 0.0:
        u3 = -half_q - math.copysign(math.sqrt(disc), half_q)
        u = math.copysign(abs(u3) ** (1.0 / 3.0), u3)
        t_big = u - third_p / u if u != 0.0 else 0.0
    else:
        r = 2.0 * math.sqrt(-third_p)
        arg = max(-1.0, min(1.0, 3.0 * q / (p * r)))
        phi = math.acos(arg) / 3.0
        t_big = r * math.cos(phi)
        x_big = abs(t_big - shift)
        t = r * math.cos(phi - 2.0 * math.pi * 1 / 3.0)
        if abs(t - shift) > x_big:
            t_big, x_big = t, abs(t - shift)
        t = r * math.cos(phi - 2.0 * math.pi * 2 / 3.0)
        if abs(t - shift) > x_big:
            t_big = t
    # _polish3(a, b, c, d, t_big - shift, 2)
    x = t_big - shift
    f = ((a * x + b) * x + c) * x + d
    for _ in (0, 1):
        if f == 0.0:
            break
        df = (3.0 * a * x + 2.0 * b) * x + c
        if df == 0.0:
            break
        x_new = x - f / df
        f_new = ((a * x_new + b) * x_new + c) * x_new + d
        if not abs(f_new) <= abs(f):
            break
        x, f = x_new, f_new
    best = big = x
    if big == 0.0:
        rest = solve_quadratic(a, b, c)
    else:
        q0 = -d / big
        rest = solve_quadratic(a, (q0 - c) / big, q0)
    for x in rest:
        # _polish3(a, b, c, d, x, 1)
        f = ((a * x + b) * x + c) * x + d
        if f != 0.0:
            df = (3.0 * a * x + 2.0 * b) * x + c
            if df != 0.0:
                x_new = x - f / df
                f_new = ((a * x_new + b) * x_new + c) * x_new + d
                if abs(f_new) <= abs(f):
                    x = x_new
        if abs(x) < abs(best):
            best = x
    return best


def _least(roots: list[float]) -> float | None:
    """The first root of least |x| (None for none)."""
    if not roots:
        return None
    best = roots[0]
    for x in roots[1:]:
        if abs(x) < abs(best):
            best = x
    return best

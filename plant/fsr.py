"""FSR board: 8 Interlink 400-series pads -> voltage dividers -> 10-bit ADC counts.

Chain per pad (force F in N on the pad, its sphere's contact force along the sole normal):
    F_eff = gain_i * F * (1 + h * s_i)           part-to-part gain (+-6 %), hysteresis branch s_i
    F_eff = f_sat * tanh(F_eff / f_sat)          film saturation (soft)
    G     = (F_eff / 1 N)^n / R_1N + 1 / R_open  conductance, Interlink power law (R ~ F^-n)
    V     = Vcc * R_m G / (1 + R_m G)            FSR from Vcc to the ADC pin, R_m to ground
    count = clip(round(V / Vcc * 1023 + noise), 0, 1023)
Hysteresis: s_i moves toward 1 while the force falls and toward 0 while it rises, over a
`hysteresis_band_n` change, so unloading reads up to +10 % force (Interlink's figure).

Why the divider is 1 kohm (not the usual 10 kohm): this robot puts 4.5 kg on 4 pads in single
support, 11 N per pad, and twice that in dynamic phases. With R = 6 kohm (F/1 N)^-0.9 the FSR is
1.3 kohm at 5.5 N (double support), 0.69 kohm at 11 N, 0.37 kohm at 22 N. A 10 kohm divider reads
906 / 956 / 985 counts there: the top 12 % of the ADC, ~5 counts per N around 11 N and ~1 per N
above 30 N, so the ZMP drowns in quantisation and saturates on impacts. The divider that spreads
a force range [F1, F2] best is about sqrt(R(F1) R(F2)); for 0.5-40 N that is ~1.3 kohm; 1 kohm
(E12) gives 84 counts at 0.5 N, 445 at 5.5 N, 602 at 11 N, 738 at 22 N, 832 at 44 N (nominal):
standing and walking loads sit mid-scale with ~15-25 counts per N at 11 N and the ADC never
reaches full scale (film saturation keeps it below ~900 counts even at 100 N).
(`python -m plant.fsr` prints this table.)
"""
from __future__ import annotations

import math

import numpy as np

from plant.noise import Noise
from plant.params import FsrParams


class FsrBoard:
    """The 8 pads and the ADC, with seeded noise."""

    def __init__(self, p: FsrParams, rng: np.random.Generator) -> None:
        self.p = p
        self.rng = rng
        n = len(p.gain)
        self.s = [0.0] * n            # hysteresis branch per pad, 0 = loading curve (floats: cheap)
        self._f_last = [0.0] * n
        self._noise = Noise(rng, n)
        self._gain = p.gain.tolist()

    def update(self, force_n: np.ndarray) -> None:
        """Advance the hysteresis state with this tick's true pad forces (N)."""
        band = self.p.hysteresis_band_n
        s, last = self.s, self._f_last
        for i, f in enumerate(_floats(force_n)):      # 8 floats: plain Python beats numpy calls here
            f = f if f > 0.0 else 0.0
            v = s[i] - (f - last[i]) / band
            s[i] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
            last[i] = f

    def counts(self, force_n: np.ndarray) -> np.ndarray:
        """ADC counts (int, 0..1023) for the true pad forces, with gain, hysteresis and noise."""
        p = self.p
        fsat, ex, g1, g0, rm = p.f_sat, p.exponent, 1.0 / p.r_at_1n, 1.0 / p.r_open, p.divider
        amax, h, sig = p.adc_max, p.hysteresis, p.noise_counts
        out = []
        for f, gain, s, n in zip(_floats(force_n), self._gain, self.s, self._noise.next_list()):
            f = (f if f > 0.0 else 0.0) * gain * (1.0 + h * s)
            fs = fsat * math.tanh(f / fsat)
            rg = rm * (fs ** ex * g1 + g0)
            c = round(rg / (1.0 + rg) * amax + sig * n)
            out.append(0 if c < 0 else (amax if c > amax else c))
        return np.array(out, dtype=np.int64)

    def sample(self, force_n: list[float]) -> list[int]:
        """update() then counts() in one pass over plain floats (the per-tick path; same numbers)."""
        p = self.p
        band = p.hysteresis_band_n
        fsat, ex, g1, g0, rm = p.f_sat, p.exponent, 1.0 / p.r_at_1n, 1.0 / p.r_open, p.divider
        amax, h, sig = p.adc_max, p.hysteresis, p.noise_counts
        tanh = math.tanh
        s_new, f_new, out = [], [], []
        for f, last, s, gain, n in zip(force_n, self._f_last, self.s, self._gain, self._noise.next_list()):
            f = f if f > 0.0 else 0.0
            s = s - (f - last) / band
            s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
            s_new.append(s)
            f_new.append(f)
            rg = rm * ((fsat * tanh(f * gain * (1.0 + h * s) / fsat)) ** ex * g1 + g0)
            c = round(rg / (1.0 + rg) * amax + sig * n)
            out.append(0 if c < 0 else (amax if c > amax else c))
        self.s, self._f_last = s_new, f_new
        return out


def _floats(x) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else list(x)


def divider_fraction(f_eff: np.ndarray, p: FsrParams) -> np.ndarray:
    """V/Vcc of the divider for effective pad forces (N), no noise."""
    fs = p.f_sat * np.tanh(np.asarray(f_eff, dtype=float) / p.f_sat)
    g = np.power(np.maximum(fs, 0.0), p.exponent) / p.r_at_1n + 1.0 / p.r_open
    rg = p.divider * g
    return rg / (1.0 + rg)


def nominal_counts_to_force(counts: np.ndarray, fsr: dict) -> np.ndarray:
    """Invert the NOMINAL chain of hsrv_hardware.json['fsr']: counts -> force (N) per pad.

    This is what a firmware does with the datasheet (no gain spread, no hysteresis known).
    """
    adc_max = 2 ** int(fsr["adc_bits"]) - 1
    v = np.clip(np.asarray(counts, dtype=float) / adc_max, 1e-6, 1 - 1e-6)
    g = v / (1.0 - v) / float(fsr["divider_ohm"]) - 1.0 / float(fsr["r_open_ohm"])
    fs = np.power(np.maximum(g, 0.0) * float(fsr["r_at_1n_ohm"]), 1.0 / float(fsr["exponent"]))
    fsat = float(fsr["f_sat_n"])
    return fsat * np.arctanh(np.clip(fs / fsat, 0.0, 0.999999))


def _table() -> None:
    from plant.params import make_params
    p = make_params(spread=False).fsr
    forces = np.array([0.5, 5.5, 11.0, 22.0, 44.0, 100.0])
    for rm in (10000.0, 2200.0, 1000.0):
        p.divider = rm
        c = divider_fraction(forces, p) * p.adc_max
        print(f"R_m {rm:7.0f} ohm: " + "  ".join(f"{f:g} N->{x:.0f}" for f, x in zip(forces, c)))


if __name__ == "__main__":
    _table()

"""sigma0 (and where the data allow, sigma1) from the presliding experiment below breakaway.

The experiment (:class:`rt_ctrl.identify.experiments.Presliding`) drives the arm at rest
with a slow torque sinusoid T(t) = A sin(2 pi f t), A well below breakaway. A LuGre
arm (or Dahl's with alpha = 1) follows it quasi-statically: the bristles take up the
torque, F = T, and the state equation with |v| << vs (g = g(0), the law's Fs) gives
on each monotonic stretch

    dq = dT / (sigma0 (1 - s T / g_s)),   s = sgn(dT),  g_s the pole of direction s

so q = q0 + Psi(t) / sigma0, Psi(t) = the integral of dT / (1 - s T / g_s) along the
record (exact per period: Psi's increment is -s g_s ln((1 - s T_j / g_s) / (1 - s
T_j-1 / g_s))), with one offset q0 for the whole record: the reversals are
continuous. The bristles' damping and the period's zero-order hold delay the response
by tau = (sigma1 + sigma2) / sigma0 + h / 2, which adds - tau Psi'(t) / sigma0: the
fit is linear least squares of the counts against (1, Psi, Psi'), so sigma0 = 1/a and
sigma1 = -c sigma0^2 - sigma0 h / 2 - sigma2 from the coefficients a of Psi and c of
Psi'. The inertia's part (J w^2 / sigma0, 1e-5 at 0.5 Hz) is left out.

The 95 % half-width of each coefficient adds three parts:

* the spread: the same fit on each period alone, Student's t over the periods
  (the encoder noise, and the quantisation where the noise dithers it);
* the quantisation's bias: the encoder's floor has an error e_j in [0, 1) count whose
  mean over the noise is, at a rest noise sigma_n (from the rest before the sinusoid,
  Sheppard's correction), at most eps(sigma_n) = sum_k exp(-2 pi^2 k^2 sigma_n^2) /
  (pi k) (the sawtooth's Fourier series smoothed by the noise), 0.5 count without
  noise; the coefficient's bias is at most eps x sum_j |w_j| (w the least-squares
  weights): a hard bound, whatever the sub-count positions were;
* the pole's error: the fit again with both poles off by the share ``pole_rel``
  (the identified Fs is an estimate; Dahl's pole is Fc).

sigma0 is determined when its coefficient's interval excludes 0 and is at most
``DETERMINED_REL`` of it; otherwise (an arm stiffer than the encoder resolves at this
amplitude, a static law's arm that does not move at all) only the lower bound
1 / (a + half-width) is given. sigma1 likewise, with sigma0's error carried into it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import stats

from rt_ctrl.identify.experiment import Phase
from rt_ctrl.identify.fit import ExperimentData, _acting
from rt_ctrl.identify.plan import Plan

#: a coefficient is determined when its 95 % half-width is at most this share of it
DETERMINED_REL = 0.5
#: the rest noise is taken from the last part of the settle phase
REST_SHARE = 0.6


@dataclass(frozen=True)
class SineFit:
    """The presliding experiment's fit (see the module docstring)."""

    amplitude_nm: float  #: the sinusoid's amplitude (the largest |T| acting) [Nm]
    poles_nm: dict[str, float]  #: g(0) per direction, as used [Nm]
    deflection_counts: float  #: the model's peak-to-peak deflection [counts]
    rest_noise_counts: float  #: sigma_n, the rest's noise (Sheppard) [counts]
    quant_eps_counts: float  #: the bound of the quantisation's mean error [counts]
    periods: int
    slope_rad_per_nm: float  #: a = 1/sigma0
    #: its 95 % half-width and the three parts of it [rad/Nm]
    slope_ci95: float
    slope_spread_ci95: float
    slope_quant_bias: float
    slope_pole_error: float
    rms_residual_counts: float
    #: sigma0 [Nm/rad] with its 95 % half-width (the wider side), None if not determined
    sigma0_nm_rad: float | None
    sigma0_ci95: float | None
    sigma0_lower_nm_rad: float  #: the lowest sigma0 the data allow (95 %); inf if none
    sigma0_upper_nm_rad: float  #: the highest (inf: no upper bound)
    #: the delay coefficient's estimate: sigma1 [Nm s/rad] and its 95 % half-width
    #: (None where sigma0 is not determined)
    sigma1_estimate_nms_rad: float | None
    sigma1_ci95: float | None
    sigma1_determined: bool

    @property
    def determined(self) -> bool:
        return self.sigma0_nm_rad is not None


def quant_eps(noise_counts: float) -> float:
    """The largest mean error of a floor quantiser [counts] (about its mean -0.5 count)
    when Gaussian noise of ``noise_counts`` dithers it; 0.5 without noise."""
    if noise_counts <= 0.05:
        return 0.5
    s = sum(
        math.exp(-2.0 * math.pi**2 * k * k * noise_counts**2) / (math.pi * k) for k in range(1, 40)
    )
    return min(0.5, s)


def psi(torque_nm: np.ndarray, poles: Mapping[float, float]) -> np.ndarray:
    """Psi at each sample (0 at the first): the sum of -s g_s ln((1 - s T_j / g_s) /
    (1 - s T_j-1 / g_s)) over the steps, s the sign of each step."""
    t0, t1 = torque_nm[:-1], torque_nm[1:]
    s = np.sign(t1 - t0)
    g = np.where(s > 0, poles[1.0], poles[-1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        inc = np.where(s == 0, 0.0, -s * g * (np.log1p(-s * t1 / g) - np.log1p(-s * t0 / g)))
    return np.concatenate([[0.0], np.cumsum(inc)])


def _design(torque: np.ndarray, poles: Mapping[float, float], period_s: float) -> np.ndarray:
    p = psi(torque, poles)
    return np.vstack([np.ones_like(p), p, np.gradient(p, period_s)]).T


def fit_sine(
    data: ExperimentData,
    plan: Plan,
    poles_nm: Mapping[float, float],
    pole_rel: float,
    counts_per_rad: float,
    b_nms_rad: float,
) -> SineFit | None:
    """The presliding experiment's record fitted; ``poles_nm`` g(0) per direction (+-1),
    ``b_nms_rad`` sigma2 (for sigma1). None if the record has no whole sinusoid."""
    sine = data.phase_starts(Phase.SINE).get(0)
    settle = data.phase_starts(Phase.SETTLE).get(0)
    if sine is None or settle is None:
        return None
    delay = plan.fit.command_delay_ticks
    h = data.period_s
    pp = plan.presliding
    r0 = data.index(settle[0] + (1.0 - REST_SHARE) * (settle[1] - settle[0]))
    rest = data.counts[r0 : data.index(sine[0])].astype(float)
    sigma_n = math.sqrt(max(float(rest.var()) - 1.0 / 12.0, 0.0)) if len(rest) > 2 else 0.0
    eps = quant_eps(sigma_n)
    # from the sinusoid's first sample to the last it acts on (its zero torque after)
    ja = max(data.index(sine[0]), 1 + delay)
    per = round(1.0 / (pp.frequency_hz * h))
    jb = min(ja + pp.periods * per + 1 + delay, len(data.t))
    n_per = (jb - ja - 1 - delay) // per
    if n_per < 2:
        return None
    torque = _acting(data.u, ja, jb, delay)
    y = data.counts[ja:jb].astype(float) / counts_per_rad
    poles = {1.0: float(poles_nm[1.0]), -1.0: float(poles_nm[-1.0])}
    amp = float(np.max(np.abs(torque)))
    if amp >= 0.98 * min(poles.values()):
        return None  # no presliding: the amplitude reaches the breakaway

    def lsq(p: Mapping[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = _design(torque, p, h)
        pinv = np.linalg.pinv(x)
        return pinv @ y, pinv, x

    coef, pinv, x = lsq(poles)
    resid = (y - x @ coef) * counts_per_rad
    blocks = []
    for k in range(n_per):
        sl = slice(k * per, (k + 1) * per)
        blocks.append(np.linalg.lstsq(x[sl], y[sl], rcond=None)[0])
    bl = np.array(blocks)
    tq = float(stats.t.ppf(0.975, n_per - 1))
    spread = tq * bl.std(axis=0, ddof=1) / math.sqrt(n_per)
    bias = eps * np.abs(pinv).sum(axis=1) / counts_per_rad
    pole_err = np.zeros(3)
    for f in (1.0 + pole_rel, 1.0 - pole_rel):
        # a pole at or below the amplitude is no presliding (the fit above refused it)
        c2, _, _ = lsq({d: max(g * f, amp / 0.98) for d, g in poles.items()})
        pole_err = np.maximum(pole_err, np.abs(c2 - coef))
    half = spread + bias + pole_err
    a, ha = float(coef[1]), float(half[1])
    c, hc = float(coef[2]), float(half[2])
    lower = 1.0 / (a + ha) if a + ha > 0.0 else math.inf
    upper = 1.0 / (a - ha) if a - ha > 0.0 else math.inf
    s0 = s0_ci = s1 = s1_ci = None
    s1_ok = False
    if a - ha > 0.0 and ha <= DETERMINED_REL * a:
        s0 = 1.0 / a
        s0_ci = upper - s0
        # sigma1 = -c sigma0^2 - sigma0 h/2 - sigma2, sigma0's error carried through
        s1 = -c * s0 * s0 - s0 * h / 2.0 - b_nms_rad
        ds1_ds0 = abs(-2.0 * c * s0 - h / 2.0)
        s1_ci = math.hypot(hc * s0 * s0, ds1_ds0 * s0_ci)
        s1_ok = s1 - s1_ci > 0.0 and s1_ci <= DETERMINED_REL * s1
    defl = float(np.ptp(x[:, 1])) * a * counts_per_rad if a > 0 else 0.0
    return SineFit(
        amp, {"positive": poles[1.0], "negative": poles[-1.0]}, defl, sigma_n, eps, n_per,
        a, ha, float(spread[1]), float(bias[1]), float(pole_err[1]),
        float(np.sqrt(np.mean(resid**2))), s0, s0_ci, lower, upper, s1, s1_ci, s1_ok,
    )  # fmt: skip

"""DOP853 with events for a small ODE in plain floats: ``solve_ivp(method="DOP853")``'s
algorithm, step for step, at a tenth of its cost per step.

The event-driven reference (:mod:`rt_ctrl.simulation.exact`) integrates each slip
phase of the closed loop, a smooth ODE in three states, with located terminal
events. ``scipy.integrate.solve_ivp`` does that with numpy arrays of three elements,
where a step costs some 300 us of array calls around a right-hand side of one
microsecond; this module is the same method with the stage sums written out as
float arithmetic (the code is generated once per number of states from the
coefficient tables), about 20 us a step.

What is the same as scipy's (SciPy 1.10 to 1.17, ``rk.py``, ``ivp.py``, ``common.py``):
the Dormand-Prince 8(5,3) coefficients (Hairer, Norsett, Wanner, *Solving ODEs I*,
II.4; the tables below are scipy's doubles); the error norm of the 5th- and
3rd-order estimators; the step-size control (safety 0.9, factors 0.2 to 10, no growth
after a rejection, 10 ulp minimum step); the initial step (Hairer's algorithm, as
``select_initial_step``); the 7th-order dense output; events detected by a sign
change of the event function between step ends (with its direction), located by
``scipy.optimize.brentq`` on the dense output to 4 eps, the integration stopped at
the first terminal one; values at ``t_eval`` from the dense output. What differs:
the order of the sums (numpy's BLAS sums stages in an order of its own), so the
results agree with solve_ivp's to rounding, not bit for bit; tests/test_exact_fast.py
compares both on the reference's cases.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

from scipy.optimize import brentq

EPS = 2.220446049250313e-16  #: machine epsilon of float64

SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
#: the order of the embedded error estimate (7): the step grows as err ** (-1/8)
ERROR_EXPONENT = -1.0 / 8.0

# scipy.integrate._ivp.dop853_coefficients, as doubles (row 12 of A is B: y_new).
C = (
    0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726,
    0.3333333333333333, 0.25, 0.3076923076923077, 0.6512820512820513, 0.6,
    0.8571428571428571, 1.0, 1.0, 0.1, 0.2, 0.7777777777777778,
)  # fmt: skip
A: dict[int, dict[int, float]] = {
    1: {0: 0.05260015195876773},
    2: {0: 0.0197250569845379, 1: 0.0591751709536137},
    3: {0: 0.02958758547680685, 2: 0.08876275643042054},
    4: {0: 0.2413651341592667, 2: -0.8845494793282861, 3: 0.924834003261792},
    5: {0: 0.037037037037037035, 3: 0.17082860872947386, 4: 0.12546768756682242},
    6: {0: 0.037109375, 3: 0.17025221101954405, 4: 0.06021653898045596, 5: -0.017578125},
    7: {0: 0.03709200011850479, 3: 0.17038392571223998, 4: 0.10726203044637328,
        5: -0.015319437748624402, 6: 0.008273789163814023},
    8: {0: 0.6241109587160757, 3: -3.3608926294469414, 4: -0.868219346841726,
        5: 27.59209969944671, 6: 20.154067550477894, 7: -43.48988418106996},
    9: {0: 0.47766253643826434, 3: -2.4881146199716677, 4: -0.590290826836843,
        5: 21.230051448181193, 6: 15.279233632882423, 7: -33.28821096898486,
        8: -0.020331201708508627},
    10: {0: -0.9371424300859873, 3: 5.186372428844064, 4: 1.0914373489967295,
         5: -8.149787010746927, 6: -18.52006565999696, 7: 22.739487099350505,
         8: 2.4936055526796523, 9: -3.0467644718982196},
    11: {0: 2.273310147516538, 3: -10.53449546673725, 4: -2.0008720582248625,
         5: -17.9589318631188, 6: 27.94888452941996, 7: -2.8589982771350235,
         8: -8.87285693353063, 9: 12.360567175794303, 10: 0.6433927460157636},
    13: {0: 0.056167502283047954, 6: 0.25350021021662483, 7: -0.2462390374708025,
         8: -0.12419142326381637, 9: 0.15329179827876568, 10: 0.00820105229563469,
         11: 0.007567897660545699, 12: -0.008298},
    14: {0: 0.03183464816350214, 5: 0.028300909672366776, 6: 0.053541988307438566,
         7: -0.05492374857139099, 10: -0.00010834732869724932, 11: 0.0003825710908356584,
         12: -0.00034046500868740456, 13: 0.1413124436746325},
    15: {0: -0.42889630158379194, 5: -4.697621415361164, 6: 7.683421196062599,
         7: 4.06898981839711, 8: 0.3567271874552811, 12: -0.0013990241651590145,
         13: 2.9475147891527724, 14: -9.15095847217987},
}  # fmt: skip
B = {
    0: 0.054293734116568765, 5: 4.450312892752409, 6: 1.8915178993145003,
    7: -5.801203960010585, 8: 0.3111643669578199, 9: -0.1521609496625161,
    10: 0.20136540080403034, 11: 0.04471061572777259,
}  # fmt: skip
E3 = {
    0: -0.18980075407240762, 5: 4.450312892752409, 6: 1.8915178993145003,
    7: -5.801203960010585, 8: -0.4226823213237919, 9: -0.1521609496625161,
    10: 0.20136540080403034, 11: 0.02265179219836082,
}  # fmt: skip
E5 = {
    0: 0.01312004499419488, 5: -1.2251564463762044, 6: -0.4957589496572502,
    7: 1.6643771824549864, 8: -0.35032884874997366, 9: 0.3341791187130175,
    10: 0.08192320648511571, 11: -0.022355307863886294,
}  # fmt: skip
D = (
    {0: -8.428938276109013, 5: 0.5667149535193777, 6: -3.0689499459498917,
     7: 2.38466765651207, 8: 2.117034582445028, 9: -0.871391583777973,
     10: 2.2404374302607883, 11: 0.6315787787694688, 12: -0.08899033645133331,
     13: 18.148505520854727, 14: -9.194632392478356, 15: -4.436036387594894},
    {0: 10.427508642579134, 5: 242.28349177525817, 6: 165.20045171727028,
     7: -374.5467547226902, 8: -22.113666853125306, 9: 7.733432668472264,
     10: -30.674084731089398, 11: -9.332130526430229, 12: 15.697238121770845,
     13: -31.139403219565178, 14: -9.35292435884448, 15: 35.81684148639408},
    {0: 19.985053242002433, 5: -387.0373087493518, 6: -189.17813819516758,
     7: 527.8081592054236, 8: -11.57390253995963, 9: 6.8812326946963,
     10: -1.0006050966910838, 11: 0.7777137798053443, 12: -2.778205752353508,
     13: -60.19669523126412, 14: 84.32040550667716, 15: 11.99229113618279},
    {0: -25.69393346270375, 5: -154.18974869023643, 6: -231.5293791760455,
     7: 357.6391179106141, 8: 93.40532418362432, 9: -37.45832313645163,
     10: 104.0996495089623, 11: 29.8402934266605, 12: -43.53345659001114,
     13: 96.32455395918828, 14: -39.17726167561544, 15: -149.72683625798564},
)  # fmt: skip

State = tuple[float, ...]
#: the right-hand side: f(t, y_0, ..., y_n-1) -> (dy_0, ..., dy_n-1)
Rhs = Callable[..., State]


def _combo(row: dict[int, float], i: int) -> str:
    return " + ".join(f"{a!r} * k{j}_{i}" for j, a in row.items())


def _unpack(name: str, n: int) -> str:
    return ", ".join(f"{name}_{i}" for i in range(n)) + ","


def _stepper_source(n: int) -> str:
    """One step with its error norm, and its dense output, for ``n`` states, the stage
    sums written out on unpacked floats (solve_ivp's rk_step, _estimate_error_norm and
    _dense_output_impl)."""
    out = ["def rk_step(f, t, y, k0, h, rtol, atol):"]
    out.append(f"    {_unpack('y', n)} = y")
    out.append(f"    {_unpack('k0', n)} = k0")
    for s in range(1, 12):
        args = ", ".join(f"y_{i} + ({_combo(A[s], i)}) * h" for i in range(n))
        out.append(f"    {_unpack(f'k{s}', n)} = f(t + {C[s]!r} * h, {args})")
    for i in range(n):
        out.append(f"    n_{i} = y_{i} + h * ({_combo(B, i)})")
    out.append(f"    y_new = ({_unpack('n', n)})")
    out.append("    k12 = f(t + h, *y_new)")
    out.append(f"    {_unpack('k12', n)} = k12")
    for i in range(n):
        out.append(f"    s_{i} = atol + max(abs(y_{i}), abs(n_{i})) * rtol")
    e5 = " + ".join(f"(({_combo(E5, i)}) / s_{i}) ** 2" for i in range(n))
    e3 = " + ".join(f"(({_combo(E3, i)}) / s_{i}) ** 2" for i in range(n))
    out.append(f"    n5 = sqrt({e5}) ** 2")
    out.append(f"    n3 = sqrt({e3}) ** 2")
    out.append("    if n5 == 0 and n3 == 0:")
    out.append("        err = 0.0")
    out.append("    else:")
    out.append(f"        err = abs(h) * n5 / sqrt((n5 + 0.01 * n3) * {n})")
    ks = ", ".join(f"({_unpack(f'k{j}', n)})" for j in range(13))
    out.append(f"    return y_new, k12, ({ks}), err")
    out.append("")
    out.append("def dense(f, t_old, y_old, y, K, h):")
    out.append("    " + ", ".join(f"({_unpack(f'k{j}', n)})" for j in range(13)) + " = K")
    out.append(f"    {_unpack('y', n)} = y_old")
    for s in (13, 14, 15):
        args = ", ".join(f"y_{i} + ({_combo(A[s], i)}) * h" for i in range(n))
        out.append(f"    {_unpack(f'k{s}', n)} = f(t_old + {C[s]!r} * h, {args})")
    out.append("    dy = (" + ", ".join(f"y[{i}] - y_{i}" for i in range(n)) + ",)")
    out.append("    F0 = dy")
    out.append("    F1 = (" + ", ".join(f"h * k0_{i} - dy[{i}]" for i in range(n)) + ",)")
    out.append(
        "    F2 = (" + ", ".join(f"2 * dy[{i}] - h * (k12_{i} + k0_{i})" for i in range(n)) + ",)"
    )
    for r, row in enumerate(D):
        terms = ", ".join(f"h * ({_combo(row, i)})" for i in range(n))
        out.append(f"    F{3 + r} = ({terms},)")
    out.append("    return (F0, F1, F2, F3, F4, F5, F6)")
    return "\n".join(out) + "\n"


_STEPPERS: dict[int, tuple[Callable[..., Any], Callable[..., Any]]] = {}


def _stepper(n: int) -> tuple[Callable[..., Any], Callable[..., Any]]:
    if n not in _STEPPERS:
        ns: dict[str, Any] = {"sqrt": math.sqrt}
        exec(_stepper_source(n), ns)
        _STEPPERS[n] = (ns["rk_step"], ns["dense"])
    return _STEPPERS[n]


def _rms(x: Sequence[float]) -> float:
    return math.sqrt(sum(v * v for v in x)) / len(x) ** 0.5


class DenseOutput:
    """The 7th-order interpolant of one step on [t_old, t]: ``self(t) -> state``."""

    __slots__ = ("F", "h", "t", "t_old", "y_old")

    def __init__(self, t_old: float, t: float, y_old: State, F: tuple[State, ...]) -> None:
        self.t_old = t_old
        self.t = t
        self.h = t - t_old
        self.y_old = y_old
        self.F = F

    def __call__(self, t: float) -> State:
        x = (t - self.t_old) / self.h
        F0, F1, F2, F3, F4, F5, F6 = self.F
        x1 = 1 - x
        return tuple(
            (((((((F6[i] * x + F5[i]) * x1 + F4[i]) * x + F3[i]) * x1 + F2[i]) * x + F1[i]) * x1
              + F0[i]) * x + self.y_old[i])
            for i in range(len(self.y_old))
        )  # fmt: skip


@dataclass(frozen=True)
class Event:
    """An event with solve_ivp's ``terminal`` and ``direction`` (+1: only rising through
    zero, -1: only falling, 0: either): the state component ``index`` (the cheap case),
    or ``fn(t, y, dy)`` with dy = f(t, y) where ``uses_rhs`` (else None)."""

    index: int | None = None
    fn: Callable[[float, State, State | None], float] | None = None
    terminal: bool = False
    direction: float = 0.0
    uses_rhs: bool = False

    def __post_init__(self) -> None:
        if (self.index is None) == (self.fn is None):
            raise ValueError("an Event needs either a state index or a function, not both")


@dataclass
class Solution:
    """What :func:`solve` did, as solve_ivp's result: ``t`` and ``y`` at the ``t_eval``
    points reached (every step end without t_eval), the events' times and states,
    ``status`` 0 (reached t_end) or 1 (a terminal event), ``n_steps`` accepted steps."""

    t: list[float] = field(default_factory=list)
    y: list[State] = field(default_factory=list)
    t_events: list[list[float]] = field(default_factory=list)
    y_events: list[list[State]] = field(default_factory=list)
    status: int = 0
    message: str = ""
    n_steps: int = 0


def initial_step(
    f: Rhs, t0: float, y0: State, f0: State, t_bound: float, max_step: float,
    rtol: float, atol: float,
) -> float:  # fmt: skip
    """Hairer's choice of the first step (as scipy's ``select_initial_step``, order 7)."""
    interval = abs(t_bound - t0)
    if interval == 0.0:
        return 0.0
    scale = [atol + abs(y) * rtol for y in y0]
    d0 = _rms([y / s for y, s in zip(y0, scale, strict=True)])
    d1 = _rms([d / s for d, s in zip(f0, scale, strict=True)])
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, interval)
    y1 = tuple(y + h0 * d for y, d in zip(y0, f0, strict=True))
    f1 = f(t0 + h0, *y1)
    d2 = _rms([(a - b) / s for a, b, s in zip(f1, f0, scale, strict=True)]) / h0
    flat = d1 <= 1e-15 and d2 <= 1e-15
    h1 = max(1e-6, h0 * 1e-3) if flat else (0.01 / max(d1, d2)) ** (1 / 8)
    return min(100 * h0, h1, interval, max_step)


def _event_value(ev: Event, f: Rhs, t: float, y: State, dy: State | None) -> float:
    if ev.index is not None:
        return y[ev.index]
    if ev.uses_rhs and dy is None:
        dy = f(t, *y)
    return cast(Callable[[float, State, State | None], float], ev.fn)(t, y, dy)


def solve(
    f: Rhs,
    t0: float,
    y0: Sequence[float],
    t_end: float,
    *,
    rtol: float,
    atol: float,
    max_step: float = math.inf,
    events: Sequence[Event] = (),
    t_eval: Sequence[float] | None = None,
) -> Solution:
    """Integrate y' = f(t, y) from t0 to t_end (> t0) with DOP853; see the module doc.

    ``t_eval``: sorted times in [t0, t_end] where the solution is wanted (None: every
    step end). Stops at the first terminal event (``status`` 1)."""
    rk_step, dense = _stepper(len(y0))
    y: State = tuple(float(x) for x in y0)
    t = float(t0)
    fy = f(t, *y)
    h_abs = initial_step(f, t, y, fy, t_end, max_step, rtol, atol)
    out = Solution(t_events=[[] for _ in events], y_events=[[] for _ in events])
    g = [_event_value(ev, f, t, y, fy) for ev in events]
    te = list(t_eval) if t_eval is not None else None
    i_eval = 0
    if te is None:
        out.t.append(t)
        out.y.append(y)
    while True:
        if t == t_end:
            out.status = 0
            break
        # ---- one step (RungeKutta._step_impl)
        min_step = 10 * abs(math.nextafter(t, math.inf) - t)
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        rejected = False
        while True:
            if h_abs < min_step:
                out.status = -1
                out.message = "Required step size is less than spacing between numbers."
                return out
            t_new = t + h_abs
            if t_new - t_end > 0:
                t_new = t_end
            h = t_new - t
            h_abs = abs(h)
            y_new, f_new, K, err = rk_step(f, t, y, fy, h, rtol, atol)
            if err < 1:
                factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, SAFETY * err**ERROR_EXPONENT)
                if rejected:
                    factor = min(1, factor)
                h_abs *= factor
                break
            h_abs *= max(MIN_FACTOR, SAFETY * err**ERROR_EXPONENT)
            rejected = True
        t_old, y_old = t, y
        t, y, fy = t_new, y_new, f_new
        out.n_steps += 1
        status = 0 if t - t_end >= 0 else None
        sol: DenseOutput | None = None
        t_stop, y_stop = t, y
        # ---- events (solve_ivp: find_active_events, handle_events)
        if events:
            g_new = [_event_value(ev, f, t, y, fy) for ev in events]
            active = []
            for i, ev in enumerate(events):
                up = g[i] <= 0 and g_new[i] >= 0
                down = g[i] >= 0 and g_new[i] <= 0
                if (
                    (up and ev.direction > 0)
                    or (down and ev.direction < 0)
                    or ((up or down) and ev.direction == 0)
                ):
                    active.append(i)
            if active:
                sol = DenseOutput(t_old, t, y_old, dense(f, t_old, y_old, y, K, h))
                roots = [_root(events[i], f, sol, t_old, t) for i in active]
                if any(events[i].terminal for i in active):
                    order = sorted(range(len(active)), key=lambda j: roots[j])
                    active = [active[j] for j in order]
                    roots = [roots[j] for j in order]
                    last = next(j for j, i in enumerate(active) if events[i].terminal)
                    active, roots = active[: last + 1], roots[: last + 1]
                    status = 1
                    t_stop = roots[-1]
                    y_stop = sol(t_stop)
                for i, r in zip(active, roots, strict=True):
                    out.t_events[i].append(r)
                    out.y_events[i].append(sol(r))
            g = g_new
        # ---- output
        if te is None:
            out.t.append(t_stop)
            out.y.append(y_stop)
        else:
            j = i_eval
            while j < len(te) and te[j] <= t_stop:
                j += 1
            if j > i_eval:
                if sol is None:
                    sol = DenseOutput(t_old, t, y_old, dense(f, t_old, y_old, y, K, h))
                for tt in te[i_eval:j]:
                    out.t.append(tt)
                    out.y.append(sol(tt))
                i_eval = j
        if status is not None:
            out.status = status
            break
    return out


def _root(ev: Event, f: Rhs, sol: DenseOutput, t_old: float, t: float) -> float:
    def g(x: float) -> float:
        return _event_value(ev, f, x, sol(x), None)

    return float(brentq(g, t_old, t, xtol=4 * EPS, rtol=4 * EPS))

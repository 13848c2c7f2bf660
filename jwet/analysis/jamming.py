"""Jamming-transition fits: φ_c from two straight lines, and power laws above φ_c.

Host-side numpy/scipy (a handful of points per run). From the paper (Meng et al. 2020):

    "We determine the jamming transition φ_c from the τ_max profile as the intersection of two
    straight lines: one fitting the response of the background state, and one fitting a
    straight line to the asymptotic behavior in the highly compacted state."

    P − P_c ∼ (φ − φ_c)^ψ,  ψ in 1.06–1.39;   Z − Z_c ∼ (φ − φ_c)^β,  β ∼ 0.87, with the
    correction to scaling Z − Z_c = (φ − φ_c)^β (1 + a(φ − φ_c)^ω + …), ω = 0.3, a = 8.94.

:func:`two_line_intersection`
    The points are sorted by φ and split into a background branch (lower φ) and a compacted
    branch; each is fitted by ordinary least squares, y = m φ + b, and φ_c is where the lines
    meet, φ_c = (b_2 − b_1)/(m_1 − m_2). The split is given (a φ value: background is φ <
    split) or chosen automatically as the one of least total squared residual over all
    splits that leave ``min_points`` (default 3) points on each side. The standard error of
    φ_c is propagated from the two fits (delta method): σ(φ_c) = √(Var ŷ_1(φ_c) +
    Var ŷ_2(φ_c)) / |m_1 − m_2|, with Var ŷ the variance of a line's prediction at φ_c.

:func:`power_law_fit`
    y − y_c = A x^β, x = φ − φ_c > 0, or with the correction to scaling
    y − y_c = A x^β (1 + a x^ω), ω = 0.3 fixed (the paper writes A = 1; a free prefactor keeps
    the fit independent of the units of y). y_c is held when given and fitted otherwise.
    Nonlinear least squares in y (scipy ``curve_fit``, trust-region reflective, β bounded to
    (0.01, 10)), started from a log–log line fit; with the correction, from several starting
    a (the residual has local minima in a) and the best fit kept. A and a are strongly
    correlated: β is well determined only over a wide range of x with little noise. Points at φ ≤ φ_c are refused
    (``below="raise"``) or dropped (``below="drop"``); at least (number of free parameters + 1)
    points must remain, so that the residual has a degree of freedom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OMEGA = 0.3  #: leading correction-to-scaling exponent (paper, after its ref. [71])


def _as_1d(name, v):
    v = np.asarray(v, dtype=float).ravel()
    if np.any(~np.isfinite(v)):
        raise ValueError(f"{name} has non-finite values")
    return v


@dataclass(frozen=True)
class Line:
    """y = slope φ + intercept fitted to n points; cov is the (slope, intercept) covariance."""

    slope: float
    intercept: float
    cov: np.ndarray
    ssr: float
    n: int

    def __call__(self, phi):
        return self.slope * np.asarray(phi, dtype=float) + self.intercept

    def prediction_var(self, phi):
        g = np.array([phi, 1.0])
        return float(g @ self.cov @ g)


def fit_line(x, y):
    """Ordinary least squares line with the parameter covariance s² (XᵀX)⁻¹, s² = SSR/(n−2)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(x)
    if n < 2:
        raise ValueError("a line needs at least 2 points")
    xm = x.mean()
    sxx = float(np.sum((x - xm) ** 2))
    if sxx == 0.0:
        raise ValueError("a line needs at least 2 distinct φ values")
    slope = float(np.sum((x - xm) * (y - y.mean())) / sxx)
    intercept = float(y.mean() - slope * xm)
    ssr = float(np.sum((y - slope * x - intercept) ** 2))
    s2 = ssr / (n - 2) if n > 2 else math.nan
    # Var m = s²/Sxx, Var b = s²(1/n + x̄²/Sxx), Cov(m, b) = −x̄ s²/Sxx
    cov = s2 * np.array([[1.0 / sxx, -xm / sxx], [-xm / sxx, 1.0 / n + xm * xm / sxx]])
    return Line(slope, intercept, cov, ssr, n)


@dataclass(frozen=True)
class TwoLineFit:
    """The jamming point from two straight lines.

    Attributes:
      phi_c: where the lines meet.
      y_c: the lines' common value there (τ_max at jamming).
      phi_c_stderr: propagated standard error of phi_c (NaN with 2 points on a side).
      split: the φ separating the branches (midway between the last background point and the
        first compacted one when chosen automatically).
      n_background: number of points on the background branch.
      background, compacted: the two fitted lines.
      ssr: total squared residual of both fits.
      in_range: phi_c lies within the range of the data.
    """

    phi_c: float
    y_c: float
    phi_c_stderr: float
    split: float
    n_background: int
    background: Line
    compacted: Line
    ssr: float
    in_range: bool


def _intersect(lo, hi, phi, y, k, split):
    dm = lo.slope - hi.slope
    if dm == 0.0:
        raise ValueError("the two lines are parallel; no jamming point")
    phi_c = (hi.intercept - lo.intercept) / dm
    se = math.sqrt(lo.prediction_var(phi_c) + hi.prediction_var(phi_c)) / abs(dm)
    return TwoLineFit(phi_c=float(phi_c), y_c=float(lo(phi_c)), phi_c_stderr=float(se),
                      split=float(split), n_background=int(k), background=lo, compacted=hi,
                      ssr=lo.ssr + hi.ssr,
                      in_range=bool(phi.min() <= phi_c <= phi.max()))


def two_line_intersection(phi, tau, split=None, *, min_points=3):
    """φ_c as the intersection of a background line and a compacted-state line.

    Args:
      phi: (n,) packing fractions (any order; sorted here).
      tau: (n,) the measure (τ_max in the paper) at those φ.
      split: a φ value: points with φ < split form the background branch; None chooses the
        split of least total squared residual.
      min_points: least number of points on each branch (≥ 2; 3 gives error bars).

    Raises:
      ValueError: mismatched or non-finite input, fewer than 2·min_points points, a branch
        with fewer than min_points points, or parallel lines.
    """
    phi = _as_1d("phi", phi)
    tau = _as_1d("tau", tau)
    if phi.shape != tau.shape:
        raise ValueError(f"phi and tau differ in length: {phi.size} vs {tau.size}")
    if min_points < 2:
        raise ValueError("min_points must be >= 2")
    n = phi.size
    if n < 2 * min_points:
        raise ValueError(f"need at least {2 * min_points} points (min_points = {min_points} "
                         f"per branch), got {n}")
    order = np.argsort(phi, kind="stable")
    phi, tau = phi[order], tau[order]
    if split is not None:
        k = int(np.searchsorted(phi, split, side="left"))
        if k < min_points or n - k < min_points:
            raise ValueError(f"split φ = {split} leaves {k} background and {n - k} compacted "
                             f"points; need at least {min_points} on each side")
        return _intersect(fit_line(phi[:k], tau[:k]), fit_line(phi[k:], tau[k:]), phi, tau, k,
                          split)
    best = None
    for k in range(min_points, n - min_points + 1):
        if phi[k - 1] == phi[k]:  # a split between equal φ is not a split in φ
            continue
        try:
            lo, hi = fit_line(phi[:k], tau[:k]), fit_line(phi[k:], tau[k:])
        except ValueError:
            continue
        if best is None or lo.ssr + hi.ssr < best[0]:
            best = (lo.ssr + hi.ssr, k, lo, hi)
    if best is None:
        raise ValueError("no admissible split (too many repeated φ values)")
    _, k, lo, hi = best
    return _intersect(lo, hi, phi, tau, k, 0.5 * (phi[k - 1] + phi[k]))


@dataclass(frozen=True)
class PowerLawFit:
    """y − y_c = prefactor · x^exponent · (1 + a x^omega), x = φ − φ_c.

    Attributes:
      exponent: ψ (stress) or β (contact number).
      prefactor: A.
      y_c: the value at φ_c (given or fitted).
      a: correction-to-scaling amplitude (NaN without the correction).
      omega: the correction exponent (NaN without the correction).
      exponent_stderr, y_c_stderr, a_stderr: standard errors from the fit covariance
        (y_c_stderr is 0 when y_c was given).
      n: number of points fitted.
      rms_residual: root-mean-square residual in y.
      phi_c: the φ_c used.
    """

    exponent: float
    prefactor: float
    y_c: float
    a: float
    omega: float
    exponent_stderr: float
    y_c_stderr: float
    a_stderr: float
    n: int
    rms_residual: float
    phi_c: float

    def __call__(self, phi):
        x = np.asarray(phi, dtype=float) - self.phi_c
        corr = 1.0 if math.isnan(self.a) else 1.0 + self.a * x**self.omega
        return self.y_c + self.prefactor * x**self.exponent * corr


def power_law_fit(phi, y, phi_c, y_c=None, *, correction=False, omega=OMEGA, below="raise"):
    """Fit y − y_c = A (φ − φ_c)^β, optionally × (1 + a (φ − φ_c)^ω) (module docstring).

    Args:
      phi, y: (n,) data above jamming.
      phi_c: the jamming packing fraction (e.g. from :func:`two_line_intersection`).
      y_c: the value at jamming (P_c, Z_c); None fits it.
      correction: add the correction-to-scaling factor with exponent ``omega``.
      below: "raise" (default) refuses points with φ ≤ φ_c, "drop" discards them.

    Raises:
      ValueError: non-finite or mismatched input, points at φ ≤ φ_c (with below="raise"),
        too few points for the free parameters, or a failed fit.
    """
    from scipy.optimize import curve_fit

    phi = _as_1d("phi", phi)
    y = _as_1d("y", y)
    if phi.shape != y.shape:
        raise ValueError(f"phi and y differ in length: {phi.size} vs {y.size}")
    if not math.isfinite(phi_c):
        raise ValueError("phi_c must be finite")
    if below not in ("raise", "drop"):
        raise ValueError(f"below must be 'raise' or 'drop', got {below!r}")
    keep = phi > phi_c
    if below == "raise" and not np.all(keep):
        raise ValueError(f"{int(np.sum(~keep))} points at φ <= φ_c = {phi_c}; a power law in "
                         "φ − φ_c needs φ > φ_c (pass below='drop' to discard them)")
    x, y = phi[keep] - phi_c, y[keep]
    fit_yc = y_c is None
    n_par = 2 + int(correction) + int(fit_yc)
    if x.size < n_par + 1:
        raise ValueError(f"need at least {n_par + 1} points above φ_c for {n_par} free "
                         f"parameters, got {x.size}")
    if np.unique(x).size < n_par:
        raise ValueError("too few distinct φ values above φ_c")

    # Starting points: log–log lines through (y − y_c0)/(1 + a0 x^ω); with the correction,
    # several a0 (the fit has local minima in a), keeping the least squared residual.
    i_lo, i_hi = np.argmin(x), np.argmax(x)
    sign = 1.0 if y[i_hi] >= y[i_lo] else -1.0
    if fit_yc:
        yc0 = y[i_lo] - sign * 0.05 * max(abs(y[i_hi] - y[i_lo]), 1e-300)
    else:
        yc0 = float(y_c)

    def model(x, *p):
        amp, beta = p[0], p[1]
        k = 2
        corr = 1.0
        if correction:
            corr = 1.0 + p[k] * x**omega
            k += 1
        yc = p[k] if fit_yc else yc0
        return yc + amp * x**beta * corr

    def start(a0):
        base = 1.0 + a0 * x**omega if correction else np.ones_like(x)
        if np.any(base <= 0):
            return None
        dy = sign * (y - yc0) / base
        ok = dy > 0
        if np.sum(ok) >= 2 and np.unique(x[ok]).size >= 2:
            b0, lna0 = np.polyfit(np.log(x[ok]), np.log(dy[ok]), 1)
            b0 = float(np.clip(b0, 0.05, 5.0))
            amp0 = sign * math.exp(lna0)
        else:
            b0, amp0 = 1.0, sign * float(np.max(np.abs(y - yc0))) / float(np.max(x))
        return [amp0, b0] + ([a0] if correction else []) + ([yc0] if fit_yc else [])

    a_starts = (0.0, 1.0, -1.0, 3.0, -0.3, 10.0, 30.0) if correction else (0.0,)
    lo = [-np.inf, 0.01] + ([-np.inf] if correction else []) + ([-np.inf] if fit_yc else [])
    hi = [np.inf, 10.0] + ([np.inf] if correction else []) + ([np.inf] if fit_yc else [])
    best, last_err = None, None
    for a0 in a_starts:
        p0 = start(a0)
        if p0 is None:
            continue
        try:
            popt, pcov = curve_fit(model, x, y, p0=p0, bounds=(lo, hi), method="trf",
                                   x_scale="jac", max_nfev=5000)
        except (RuntimeError, ValueError) as err:
            last_err = err
            continue
        ssr = float(np.sum((model(x, *popt) - y) ** 2))
        if best is None or ssr < best[0]:
            best = (ssr, popt, pcov)
    if best is None:
        raise ValueError(f"power-law fit failed: {last_err}")
    _, popt, pcov = best
    perr = np.sqrt(np.clip(np.diag(pcov), 0.0, np.inf)) if np.all(np.isfinite(pcov)) \
        else np.full(len(popt), np.nan)
    k = 2
    a = a_se = math.nan
    if correction:
        a, a_se = float(popt[k]), float(perr[k])
        k += 1
    if fit_yc:
        yc, yc_se = float(popt[k]), float(perr[k])
    else:
        yc, yc_se = yc0, 0.0
    rms = float(np.sqrt(np.mean((model(x, *popt) - y) ** 2)))
    return PowerLawFit(exponent=float(popt[1]), prefactor=float(popt[0]), y_c=yc, a=a,
                       omega=float(omega) if correction else math.nan,
                       exponent_stderr=float(perr[1]), y_c_stderr=yc_se, a_stderr=a_se,
                       n=int(x.size), rms_residual=rms, phi_c=float(phi_c))


# --------------------------------------------------------------------------------------
# φ_c and the exponent together: the hinge y = y_0 + A max(φ − φ_c, 0)^β


@dataclass(frozen=True)
class HingeFit:
    """y = y_0 + A · max(φ − φ_c, 0)^β with φ_c fitted (:func:`hinge_fit`).

    Attributes:
      phi_c, exponent, prefactor, y0: the fitted parameters.
      phi_c_stderr, exponent_stderr: from the profile of the squared residual in φ_c
        (curvature of SSR(φ_c), each φ_c with the other parameters refitted:
        σ² = 2 s² / SSR''(φ_c), s² = SSR/(n − 4)) and from the fit covariance at φ_c.
      n_above: number of points at φ > φ_c.
      rms_residual: root-mean-square residual.
    """

    phi_c: float
    exponent: float
    prefactor: float
    y0: float
    phi_c_stderr: float
    exponent_stderr: float
    n_above: int
    rms_residual: float

    def __call__(self, phi):
        x = np.maximum(np.asarray(phi, dtype=float) - self.phi_c, 0.0)
        return self.y0 + self.prefactor * x**self.exponent


def _fit_above(phi, y, phi_c, y0, exponent_bounds):
    """(A, β, SSR, cov) of y − y0 = A x^β over x = φ − φ_c > 0, the points below held at y0."""
    from scipy.optimize import curve_fit

    x = np.maximum(phi - phi_c, 0.0)
    above = x > 0
    if np.sum(above) < 3:
        return None
    dy = y[above] - y0
    sign = 1.0 if np.mean(dy) >= 0 else -1.0
    ok = sign * dy > 0
    if np.sum(ok) >= 2 and np.unique(x[above][ok]).size >= 2:
        b0, la = np.polyfit(np.log(x[above][ok]), np.log(sign * dy[ok]), 1)
        b0 = float(np.clip(b0, exponent_bounds[0] * 1.01, exponent_bounds[1] * 0.99))
        a0 = sign * math.exp(la)
    else:
        b0, a0 = 1.0, float(np.mean(dy)) / float(np.mean(x[above]))

    def model(xx, amp, beta):
        return amp * xx**beta

    try:
        popt, pcov = curve_fit(model, x[above], dy, p0=[a0, b0],
                               bounds=([-np.inf, exponent_bounds[0]], [np.inf, exponent_bounds[1]]),
                               method="trf", x_scale="jac", max_nfev=5000)
    except (RuntimeError, ValueError):
        return None
    ssr = float(np.sum((model(x[above], *popt) - dy) ** 2) + np.sum((y[~above] - y0) ** 2))
    return float(popt[0]), float(popt[1]), ssr, pcov


def hinge_fit(phi, y, *, y0=None, exponent_bounds=(0.2, 4.0), n_grid=200, min_above=4):
    """Joint fit of φ_c and the exponent where φ_c is not known.

    y = y_0 + A max(φ − φ_c, 0)^β: the background y_0 below φ_c (held when given — e.g. 0
    for the pressure of a dry pack at zero load — otherwise the mean of the points below
    φ_c), a power law above. The model is not differentiable in φ_c when β < 1, so φ_c is
    found by profiling: on a grid of ``n_grid`` φ_c over the data's range (leaving
    ``min_above`` points above), (A, β) are fitted by nonlinear least squares, and the grid
    minimum of the total squared residual is refined by a bounded scalar minimisation.
    The standard error of φ_c is from the curvature of that profile (see
    :class:`HingeFit`), NaN where the profile is flat or kinked.

    Raises:
      ValueError: mismatched or non-finite input, fewer than ``min_above`` + 2 points, no
        admissible fit.
    """
    from scipy.optimize import minimize_scalar

    phi = _as_1d("phi", phi)
    y = _as_1d("y", y)
    if phi.shape != y.shape:
        raise ValueError(f"phi and y differ in length: {phi.size} vs {y.size}")
    if phi.size < min_above + 2:
        raise ValueError(f"need at least {min_above + 2} points, got {phi.size}")
    order = np.argsort(phi, kind="stable")
    phi, y = phi[order], y[order]
    hi = phi[-min_above]              # φ_c below the min_above-th largest φ
    lo = phi[0] - 0.5 * (phi[1] - phi[0])

    def profile(pc):
        if y0 is None:
            below = phi <= pc
            base = float(np.mean(y[below])) if below.any() else float(y[0])
        else:
            base = float(y0)
        r = _fit_above(phi, y, pc, base, exponent_bounds)
        return (math.inf, None, base) if r is None else (r[2], r, base)

    grid = np.linspace(lo, hi, n_grid, endpoint=False)
    ssr = np.array([profile(pc)[0] for pc in grid])
    if not np.any(np.isfinite(ssr)):
        raise ValueError("hinge fit failed at every φ_c")
    k = int(np.argmin(ssr))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    res = minimize_scalar(lambda pc: profile(pc)[0], bounds=(a, b), method="bounded",
                          options={"xatol": 1e-7 * max(1.0, abs(grid[k]))})
    pc = float(res.x) if res.fun <= ssr[k] else float(grid[k])
    s_best, fit, base = profile(pc)
    amp, beta, _, pcov = fit
    n = phi.size
    n_free = 3 + int(y0 is None)
    s2 = s_best / max(n - n_free, 1)
    h = max(1e-4 * (phi[-1] - phi[0]), 1e-9)
    curv = (profile(pc + h)[0] - 2 * s_best + profile(pc - h)[0]) / h**2
    se_pc = math.sqrt(2 * s2 / curv) if curv > 0 and math.isfinite(curv) else math.nan
    se_b = float(math.sqrt(max(pcov[1, 1], 0.0))) if np.all(np.isfinite(pcov)) else math.nan
    return HingeFit(phi_c=pc, exponent=beta, prefactor=amp, y0=base, phi_c_stderr=se_pc,
                    exponent_stderr=se_b, n_above=int(np.sum(phi > pc)),
                    rms_residual=math.sqrt(s_best / n))


# --------------------------------------------------------------------------------------
# the paper's analysis of one run: φ_c from τ_max, then P_c, ψ, Z_c, β


@dataclass(frozen=True)
class JammingAnalysis:
    """The jamming metrics of one series (a coupled run, or a compression).

    Attributes:
      phi_c, phi_c_stderr: the two-line intersection on τ_max(φ) (:func:`two_line_intersection`).
      tau_fit: that fit.
      pressure_fit: P − P_c = A (φ − φ_c)^ψ, P_c fitted (None when too few points above φ_c).
      contact_fit: Z − Z_c = A (φ − φ_c)^β (1 + a (φ − φ_c)^ω), Z_c fitted, with the
        correction to scaling (None when too few points; ``contact_fit_plain`` without it).
      notes: why a fit is missing. A φ_c outside the data's φ range (the series never
        crosses the kink) leaves the power laws out.
    """

    phi_c: float
    phi_c_stderr: float
    tau_fit: TwoLineFit | None
    pressure_fit: PowerLawFit | None
    contact_fit: PowerLawFit | None
    contact_fit_plain: PowerLawFit | None
    notes: tuple = ()

    @property
    def psi(self):
        return self.pressure_fit.exponent if self.pressure_fit else math.nan

    @property
    def p_c(self):
        return self.pressure_fit.y_c if self.pressure_fit else math.nan

    @property
    def beta(self):
        return self.contact_fit.exponent if self.contact_fit else (
            self.contact_fit_plain.exponent if self.contact_fit_plain else math.nan)

    @property
    def z_c(self):
        f = self.contact_fit or self.contact_fit_plain
        return f.y_c if f else math.nan

    def as_dict(self) -> dict:
        cf = self.contact_fit
        return dict(phi_c=self.phi_c, phi_c_stderr=self.phi_c_stderr, psi=self.psi,
                    psi_stderr=self.pressure_fit.exponent_stderr if self.pressure_fit else math.nan,
                    p_c=self.p_c, z_c=self.z_c, beta=self.beta,
                    beta_plain=self.contact_fit_plain.exponent if self.contact_fit_plain else math.nan,
                    correction_a=cf.a if cf else math.nan,
                    n_above=self.pressure_fit.n if self.pressure_fit else 0,
                    phi_c_in_range=bool(self.tau_fit.in_range) if self.tau_fit else False,
                    notes=list(self.notes))


def analyse_jamming(phi, tau, pressure, z, *, min_points=3) -> JammingAnalysis:
    """The paper's Fig. 3 analysis of one series: φ_c, then P_c and ψ, Z_c and β.

    Non-finite points (φ undefined before any invasion, say) are dropped. Each fit that
    cannot be made leaves None and a note, so that a sweep reports every run.
    """
    phi, tau, pressure, z = (np.asarray(v, dtype=float).ravel() for v in (phi, tau, pressure, z))
    ok = np.isfinite(phi) & np.isfinite(tau) & np.isfinite(pressure) & np.isfinite(z)
    phi, tau, pressure, z = phi[ok], tau[ok], pressure[ok], z[ok]
    notes = []
    try:
        tl = two_line_intersection(phi, tau, min_points=min_points)
    except ValueError as err:
        return JammingAnalysis(math.nan, math.nan, None, None, None, None, (f"φ_c: {err}",))
    if not tl.in_range:
        notes.append(f"φ_c = {tl.phi_c:.4f} lies outside the data [{phi.min():.4f}, {phi.max():.4f}]: no "
                     "jamming transition in this series; no power laws fitted")
        return JammingAnalysis(tl.phi_c, tl.phi_c_stderr, tl, None, None, None, tuple(notes))
    fits = {}
    for name, y, corr in (("P", pressure, False), ("Z", z, True), ("Z plain", z, False)):
        try:
            fits[name] = power_law_fit(phi, y, tl.phi_c, correction=corr, below="drop")
        except ValueError as err:
            fits[name] = None
            notes.append(f"{name}: {err}")
    return JammingAnalysis(tl.phi_c, tl.phi_c_stderr, tl, fits["P"], fits["Z"], fits["Z plain"], tuple(notes))

"""The paper's Figs. 1–4 from a sweep (:mod:`jwet.analysis.sweepfile`) or one run.

- :func:`fig1_morphology`: the invading fluid at breakthrough (the last snapshot) on the
  θ × φ0 grid, each cell labelled with its regime (Meng et al. 2020, Fig. 1).
- :func:`fig2_signals`: P*_inj(t) and φ(t) of the chosen runs against t/t_bt, crosses at
  the jamming transition (Fig. 2).
- :func:`fig3_jamming`: τ_max, P, Z against φ with the two-line fit of φ_c, the power laws
  P − P_c ∝ (φ − φ_c)^ψ and Z − Z_c ∝ (φ − φ_c)^β (log–log insets), and the zero-load
  jamming point of a dry compression when given (Fig. 3).
- :func:`fig4_phase_diagram`: trajectories in (P*_inj, 1/φ), one axis for P* < 0 and one for
  P* > 0 (different scales, as the paper), the jamming points, the transition line through
  them (least squares in 1/φ_c against P*, the zero-load point included) and the jammed
  (grey) and unjammed (blue) regions (Fig. 4). The 1/φ axis points down, so compaction
  moves a trajectory up, as in the paper.

Each returns a matplotlib Figure (and saves it when given ``path``). The jamming analysis
of a member is :func:`member_jamming` (:func:`jwet.analysis.jamming.analyse_jamming` on its
measures, φ from :meth:`Member.jamming_phi`).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection, PolyCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from jwet.analysis.jamming import analyse_jamming  # noqa: E402

INVADED = 2
REGIME_COLOURS = {"I": "tab:red", "II": "tab:orange", "III": "tab:green", "IV": "tab:blue", "?": "0.4"}


def _save(fig, path):
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def member_jamming(m):
    """The jamming analysis of one member (cached on it)."""
    cached = getattr(m, "_jamming", None)
    if cached is None:
        ms = m.measures
        cached = analyse_jamming(m.jamming_phi(), ms["tau_max"], ms["pressure_grains"], ms["contact_number"])
        m._jamming = cached
    return cached


def jamming_time(m, ja=None):
    """The first measure time at which φ reaches φ_c (NaN if never or φ_c unknown)."""
    ja = member_jamming(m) if ja is None else ja
    phi = m.jamming_phi()
    if not math.isfinite(ja.phi_c):
        return math.nan
    hit = np.flatnonzero(np.isfinite(phi) & (phi >= ja.phi_c))
    return float(m.measures["time"][hit[0]]) if hit.size else math.nan


def draw_morphology(ax, m, k=-1, *, mm=1e3):
    """The invaded pores (blue) and the grains (white disks) of snapshot k of member m."""
    n = m.n_snapshots()
    if n == 0:
        ax.text(0.5, 0.5, "no snapshot", ha="center", va="center", transform=ax.transAxes)
        return
    pos, state, tri = m.snapshot(k % n)
    inv = state == INVADED
    ax.add_collection(PolyCollection(tri[inv] * mm, facecolor="tab:blue", edgecolor="none"))
    radius = m.radius[: pos.shape[0]]
    ax.add_collection(PatchCollection([Circle((x * mm, y * mm), r * mm) for (x, y), r in zip(pos, radius)],
                                      facecolor="white", edgecolor="0.3", linewidth=0.1))
    r_out = float(m.scene.get("outer_radius", np.max(np.linalg.norm(pos, axis=1)))) * mm
    ax.add_patch(Circle((0, 0), r_out, fill=False, color="0.3", lw=0.6))
    ax.set_xlim(-1.03 * r_out, 1.03 * r_out)
    ax.set_ylim(-1.03 * r_out, 1.03 * r_out)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def fig1_morphology(sweep, *, path=None, borderline=True):
    """Fig. 1: morphology at breakthrough, θ across (decreasing, drainage left), φ0 up."""
    thetas = sorted(sweep.contact_angles, reverse=True)
    phis = sorted(sweep.phi0s)
    nt, nph = len(thetas), len(phis)
    fig, axes = plt.subplots(nph, nt, figsize=(1.9 * nt + 0.8, 1.9 * nph + 0.8), dpi=150, squeeze=False)
    for i, phi0 in enumerate(phis):
        for j, theta in enumerate(thetas):
            ax = axes[nph - 1 - i, j]
            ms = sweep.at(theta, phi0)
            if i == 0:
                ax.set_xlabel(f"θ = {theta:g}°", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"φ0 = {phi0:.2f}", fontsize=9)
            if not ms:                       # a cell not run: an empty frame
                ax.set_xticks([])
                ax.set_yticks([])
                for sp in ax.spines.values():
                    sp.set_visible(False)
                continue
            m = ms[0]
            draw_morphology(ax, m)
            label = m.regime
            if m.status != "breakthrough":
                ax.text(0.5, 0.02, f"{m.status} ({m.steps['time'].size} steps)", transform=ax.transAxes,
                        ha="center", va="bottom", fontsize=5, color="0.3")
            flag = any("borderline" in r for r in m.info.get("reasons", [])) if borderline else False
            ax.text(0.04, 0.96, label + ("*" if flag else ""), transform=ax.transAxes, ha="left", va="top",
                    fontsize=10, fontweight="bold", color=REGIME_COLOURS.get(label, "k"),
                    bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1))
    fig.suptitle("invading fluid at breakthrough (or at the step cap, noted); I fracturing, II frictional fingers, III capillary invasion, "
                 "IV capillary compaction (* borderline)", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def representative(sweep, phi0=0.77):
    """The members at φ0 (nearest available), by decreasing θ: the runs of Figs. 2 and 3."""
    phis = np.asarray(sweep.phi0s)
    target = float(phis[np.argmin(np.abs(phis - phi0))])
    return sorted(sweep.at_phi0(target) if hasattr(sweep, "at_phi0") else
                  [m for m in sweep.members if abs(m.phi0 - target) < 1e-6], key=lambda m: m.contact_angle)


def fig2_signals(members, *, path=None):
    """Fig. 2: (a) P*_inj against t/t_bt, (b) φ against t/t_bt; crosses at jamming."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(5.2, 5.6), dpi=150, sharex=True)
    for m in members:
        colour = None
        t_bt = float(m.steps["time"][-1]) if m.steps["time"].size else 1.0
        t_bt = t_bt if t_bt > 0 else 1.0
        ft, fp = m.flow.get("time", m.steps["time"]), m.flow.get("inlet_pressure", m.steps["inlet_pressure"])
        (line,) = a.plot(ft / t_bt, fp / m.pressure_scale, lw=0.6, drawstyle="steps-post",
                         label=f"θ = {m.contact_angle:g}° ({m.regime})")
        colour = line.get_color()
        phi = m.jamming_phi()
        b.plot(m.measures["time"] / t_bt, phi, "-", lw=1.0, color=colour)
        tj = jamming_time(m)
        if math.isfinite(tj):
            pj = float(np.interp(tj, ft, fp)) / m.pressure_scale if ft.size else math.nan
            a.plot([tj / t_bt], [pj], "x", ms=8, mew=2, color=colour)
            b.plot([tj / t_bt], [member_jamming(m).phi_c], "x", ms=8, mew=2, color=colour)
    a.axhline(0.0, color="0.5", lw=0.5)
    a.set_ylabel(r"$P^*_{inj} = P_{inj}/(\gamma/d)$")
    a.legend(fontsize=7)
    b.set_ylabel(r"$\phi$ (outside the cavity; inside the interface if $\bar P^* < 0$)", fontsize=8)
    b.set_xlabel(r"$t / t_{bt}$")
    phi0s = sorted({m.phi0 for m in members})
    a.set_title("(a) injection pressure, (b) packing density; x: jamming, φ0 = "
                + ", ".join(f"{p:.2f}" for p in phi0s), fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def fig3_jamming(members, *, zero_load=None, path=None):
    """Fig. 3: τ_max, P, Z against φ with the fits; insets: log–log above φ_c.

    ``zero_load``: optional (CompressionSeries, ZeroLoadJamming) of the dry grains, drawn
    as grey points and a dashed vertical line at its φ_c.
    """
    fig, axes = plt.subplots(3, 1, figsize=(5.4, 8.4), dpi=150, sharex=True)
    keys = (("tau_max", r"$\tau_{max}$ [Pa]"), ("pressure_grains", "P [Pa]"), ("contact_number", "Z"))
    insets = [None, axes[1].inset_axes([0.08, 0.55, 0.32, 0.4]), axes[2].inset_axes([0.08, 0.55, 0.32, 0.4])]
    for m in members:
        ja = member_jamming(m)
        phi = m.jamming_phi()
        ok = np.isfinite(phi)
        colour = None
        for ax, (key, _) in zip(axes, keys):
            y = np.asarray(m.measures[key])
            (pts,) = ax.plot(phi[ok], y[ok], "o", ms=2.5, color=colour,
                             label=f"θ = {m.contact_angle:g}°, φ0 = {m.phi0:.2f}" if key == "tau_max" else None)
            colour = pts.get_color()
        if ja.tau_fit is not None and ja.tau_fit.in_range:   # no line to a φ_c the data never reach
            tl = ja.tau_fit
            xs = np.linspace(np.nanmin(phi), np.nanmax(phi), 50)
            lo, hi = xs[xs <= tl.phi_c], xs[xs >= tl.phi_c]
            axes[0].plot(np.r_[lo, tl.phi_c], tl.background(np.r_[lo, tl.phi_c]), "--", lw=0.8, color=colour)
            axes[0].plot(np.r_[tl.phi_c, hi], tl.compacted(np.r_[tl.phi_c, hi]), "-", lw=0.8, color=colour)
            for ax in axes:
                ax.axvline(ja.phi_c, color=colour, lw=0.6, ls=":")
            axes[0].plot([ja.phi_c], [tl.y_c], "x", ms=8, mew=2, color=colour)
        for ax, ins, fit, key in ((axes[1], insets[1], ja.pressure_fit, "pressure_grains"),
                                  (axes[2], insets[2], ja.contact_fit or ja.contact_fit_plain, "contact_number")):
            if fit is None:
                continue
            above = ok & (phi > ja.phi_c)
            xs = np.linspace(ja.phi_c + 1e-6, np.nanmax(phi), 60)
            ax.plot(xs, fit(xs), "-", lw=0.8, color=colour)
            dx = phi[above] - ja.phi_c
            dy = np.asarray(m.measures[key])[above] - fit.y_c
            good = dy > 0
            ins.loglog(dx[good], dy[good], "o", ms=2, color=colour)
            ins.loglog(xs - ja.phi_c, fit(xs) - fit.y_c, "-", lw=0.8, color=colour)
    if zero_load is not None:
        series, jp = zero_load
        for ax, y in zip(axes, (series.tau_max, series.pressure, series.z)):
            ax.plot(series.phi, y, "s", ms=2.5, color="0.55", label="dry compression" if ax is axes[0] else None)
            ax.axvline(jp.phi_c, color="0.4", lw=0.8, ls="--")
    insets[1].set_title(r"$P-P_c$ vs $\phi-\phi_c$", fontsize=6)
    insets[2].set_title(r"$Z-Z_c$ vs $\phi-\phi_c$", fontsize=6)
    from matplotlib.ticker import NullFormatter

    for ins in insets[1:]:
        ins.tick_params(labelsize=5)
        ins.xaxis.set_minor_formatter(NullFormatter())
        ins.yaxis.set_minor_formatter(NullFormatter())
    for ax, (_, label) in zip(axes, keys):
        ax.set_ylabel(label)
    for ax in axes[:2]:            # τ_max, P ≥ 0 (compression positive): zero to 1 Pa linear
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0.0)
    axes[2].set_xlabel(r"$\phi$")
    axes[0].legend(fontsize=6, loc="lower right")
    axes[0].set_title("(a) τ_max: two-line φ_c (x), (b) P, (c) Z with power laws above φ_c", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def transition_line(points):
    """Least-squares 1/φ_c = a + b P* through jamming points [(P*, 1/φ_c), …]; (a, b), b = 0
    for a single point, None for none."""
    pts = [(x, y) for x, y in points if math.isfinite(x) and math.isfinite(y)]
    if not pts:
        return None
    x, y = np.array(pts).T
    if len(pts) == 1 or np.ptp(x) == 0:
        return float(np.mean(y)), 0.0
    b, a = np.polyfit(x, y, 1)
    return float(a), float(b)


def fig4_phase_diagram(sweep, *, zero_load_phi_c=None, path=None, negative_fraction=0.35):
    """Fig. 4: trajectories in (P*_inj, 1/φ) with jamming points, transition line, regions."""
    fig, (axn, axp) = plt.subplots(1, 2, figsize=(7.2, 4.6), dpi=150, sharey=True,
                                   gridspec_kw=dict(width_ratios=[negative_fraction, 1 - negative_fraction],
                                                    wspace=0.04))
    jpts = []
    xs_all, ys_all = [], []
    for m in sweep.members:
        x = m.p_star_at_measures()
        phi = m.jamming_phi()
        ok = np.isfinite(x) & np.isfinite(phi) & (phi > 0)
        if not ok.any():
            continue
        y = 1.0 / phi[ok]
        x = x[ok]
        xs_all.append(x)
        ys_all.append(y)
        colour = REGIME_COLOURS.get(m.regime, "k")
        for ax in (axn, axp):
            ax.plot(x, y, "-", lw=0.7, color=colour, alpha=0.85)
            ax.plot(x[:1], y[:1], "o", ms=3, color=colour, mfc="white")
        ja = member_jamming(m)
        tj = jamming_time(m, ja)
        if math.isfinite(tj) and ja.tau_fit is not None and ja.tau_fit.in_range:
            k = int(np.argmin(np.abs(m.measures["time"] - tj)))
            pj = float(m.p_star_at_measures()[k])
            jpts.append((pj, 1.0 / ja.phi_c))
    if zero_load_phi_c is not None and math.isfinite(zero_load_phi_c):
        jpts.append((0.0, 1.0 / zero_load_phi_c))
    x_all = np.concatenate(xs_all) if xs_all else np.array([-1.0, 1.0])
    y_all = np.concatenate(ys_all) if ys_all else np.array([1.15, 1.25])
    xneg = min(float(np.min(x_all)), -0.1) * 1.1
    xpos = max(float(np.max(x_all)), 0.1) * 1.1
    pad = 0.05 * max(np.ptp(y_all), 0.02)
    ylo = float(min(np.min(y_all), *(p[1] for p in jpts))) - pad if jpts else float(np.min(y_all)) - pad
    yhi = float(max(np.max(y_all), *(p[1] for p in jpts))) + pad if jpts else float(np.max(y_all)) + pad
    line = transition_line(jpts)
    for ax, (x0, x1) in ((axn, (xneg, 0.0)), (axp, (0.0, xpos))):
        gx = np.linspace(x0, x1, 50)
        if line is not None:
            a, b = line
            gy = a + b * gx
            ax.fill_between(gx, ylo, gy, color="0.85", zorder=0, label="jammed" if ax is axp else None)
            ax.fill_between(gx, gy, yhi, color="#cfe3f7", zorder=0, label="unjammed" if ax is axp else None)
            ax.plot(gx, gy, "k-", lw=1.0, label="transition line" if ax is axp else None)
        for pj, yj in jpts:
            ax.plot([pj], [yj], "D", ms=5, color="red", mec="k", zorder=5)
        ax.set_xlim(x0, x1)
        ax.axvline(0.0, color="0.3", lw=0.6)
    axn.set_ylim(yhi, ylo)       # 1/φ decreasing upwards: compaction moves up, as the paper
    axn.set_ylabel(r"$1/\phi$")
    axn.set_xlabel(r"$P^*_{inj} < 0$")
    axp.set_xlabel(r"$P^*_{inj} = P_{inj}/(\gamma/d) > 0$")
    for lab, col in REGIME_COLOURS.items():
        if lab != "?":
            axp.plot([], [], "-", color=col, label=f"regime {lab}")
    axp.plot([], [], "D", color="red", mec="k", label="jamming points")
    axp.legend(fontsize=6, loc="lower right")
    fig.suptitle("phase diagram of jamming: trajectories (o: start), jamming points, transition line", fontsize=8)
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.12, top=0.92)
    fig.transition_line = line
    fig.jamming_points = jpts
    return _save(fig, path)


def paper_figures(sweep, out_dir, *, tag="sweep", phi0=0.77, zero_load=None):
    """Figs. 1–4 of ``sweep`` into ``out_dir`` as fig{1..4}_<tag>_*.png; returns the paths."""
    out_dir = Path(out_dir)
    rep = representative(sweep, phi0)
    paths = [out_dir / f"fig1_{tag}_morphology.png", out_dir / f"fig2_{tag}_signals.png",
             out_dir / f"fig3_{tag}_jamming.png", out_dir / f"fig4_{tag}_phase_diagram.png"]
    fig1_morphology(sweep, path=paths[0])
    fig2_signals(rep, path=paths[1])
    fig3_jamming(rep, zero_load=zero_load, path=paths[2])
    fig4_phase_diagram(sweep, zero_load_phi_c=zero_load[1].phi_c_interior if zero_load else None, path=paths[3])
    plt.close("all")
    return paths


def sweep_numbers(sweep) -> dict:
    """Per member: regime, reasons, borderline flags, jamming fit numbers, compaction and
    suction measures; the table of the members at φ0 = 0.77 by θ."""
    rows = []
    for m in sweep.members:
        ja = member_jamming(m)
        p = m.steps["inlet_pressure"]
        rows.append(dict(
            theta=m.contact_angle, phi0=m.phi0, status=m.status, regime=m.regime,
            borderline=[r for r in m.info.get("reasons", []) if "borderline" in r],
            coupling_steps=int(m.steps["time"].size), n_measures=int(m.measures["time"].size),
            mean_p_star=m.mean_p_star, min_p_inj_pa=float(p.min()) if p.size else math.nan,
            mean_p_inj_pa=m.mean_p_star * m.pressure_scale,
            phi_outside_first_last=[float(m.measures["phi_outside"][0]), float(m.measures["phi_outside"][-1])],
            phi_invaded_last=float(m.measures["phi_invaded"][-1]),
            wall_time_s=float(m.info.get("wall_time_s", math.nan)),
            jamming=ja.as_dict()))
    return dict(members=rows)

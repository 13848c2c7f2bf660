"""``jwet plot`` and ``jwet animate``: the paper's figures and the morphology movie.

    jwet plot FILE [--out DIR] [--phi0 0.77] [--figures 1 2 3 4]
    jwet animate RUN.h5 [--out movie.gif] [--fps 5] [--every 1]

``FILE`` is a run.h5 (``jwet run``) or a sweep file (:mod:`jwet.analysis.sweepfile`).
Registered by :func:`add_parsers` on the main parser's subparsers.
"""

from __future__ import annotations

import sys
from pathlib import Path


def cmd_plot(args) -> int:
    from jwet.analysis import figures as fg
    from jwet.analysis.sweepfile import load_sweep

    sweep = load_sweep(args.file)
    out = Path(args.out or Path(args.file).with_suffix("").name + "_figures")
    tag = Path(args.file).stem
    rep = fg.representative(sweep, args.phi0)
    makers = {"1": (f"fig1_{tag}_morphology.png", lambda p: fg.fig1_morphology(sweep, path=p)),
              "2": (f"fig2_{tag}_signals.png", lambda p: fg.fig2_signals(rep, path=p)),
              "3": (f"fig3_{tag}_jamming.png", lambda p: fg.fig3_jamming(rep, path=p)),
              "4": (f"fig4_{tag}_phase_diagram.png", lambda p: fg.fig4_phase_diagram(sweep, path=p))}
    print(f"jwet plot: {args.file}: {len(sweep.members)} run(s), θ = "
          f"{', '.join(f'{t:g}' for t in sweep.contact_angles)} deg, φ0 = {', '.join(f'{p:.2f}' for p in sweep.phi0s)}")
    for m in sweep.members:
        ja = fg.member_jamming(m)
        print(f"  θ {m.contact_angle:5g}°  φ0 {m.phi0:.2f}  regime {m.regime:3s}  φ_c {ja.phi_c:.4f} ± "
              f"{ja.phi_c_stderr:.4f}  ψ {ja.psi:.2f}  Z_c {ja.z_c:.2f}  β {ja.beta:.2f}")
    for key in args.figures:
        name, make = makers[key]
        make(out / name)
        print(f"  wrote {out / name}")
    return 0


def cmd_animate(args) -> int:
    from jwet.animate import animate_run

    out = Path(args.out or Path(args.file).with_suffix(".gif"))
    animate_run(args.file, out, fps=args.fps, every=args.every)
    print(f"jwet animate: wrote {out}")
    return 0


def add_parsers(sub) -> None:
    """Add the ``plot`` and ``animate`` subcommands to ``sub`` (argparse subparsers)."""
    p = sub.add_parser("plot", help="the paper's Figs. 1-4 from a run.h5 or a sweep file")
    p.add_argument("file", help="run.h5 (jwet run) or a sweep file")
    p.add_argument("--out", help="output folder (default <file>_figures)")
    p.add_argument("--phi0", type=float, default=0.77, help="phi0 of the runs of Figs. 2 and 3 (nearest taken)")
    p.add_argument("--figures", nargs="+", default=["1", "2", "3", "4"], choices=["1", "2", "3", "4"])
    p.set_defaults(func=cmd_plot)
    a = sub.add_parser("animate", help="the morphology of a run over time as a GIF (one frame per snapshot)")
    a.add_argument("file", help="run.h5")
    a.add_argument("--out", help="output GIF (default <file>.gif)")
    a.add_argument("--fps", type=float, default=5.0)
    a.add_argument("--every", type=int, default=1, help="keep one snapshot in EVERY")
    a.set_defaults(func=cmd_animate)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="jwet")
    add_parsers(ap.add_subparsers(dest="command", required=True))
    ns = ap.parse_args()
    sys.exit(ns.func(ns))

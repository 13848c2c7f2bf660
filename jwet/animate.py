"""The morphology of a run over time as an animated GIF: one frame per snapshot.

The paper's supplemental videos show the invading fluid and the grains as the injection
goes on; a run records a snapshot (grain positions, pore states and triangles) at every
measure (:func:`jwet.io.save_simulation`, ``/snapshots``). Frames are drawn by
:func:`jwet.analysis.figures.draw_morphology` and written by matplotlib's ``PillowWriter``
(pillow comes with matplotlib): frame k is snapshot k, titled with its time and P*_inj.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402


def animate_run(run, out, *, fps: float = 5.0, dpi: int = 100, every: int = 1) -> Path:
    """Write ``out`` (GIF) from ``run`` (a run.h5 path or a :class:`~jwet.analysis.sweepfile.Member`).

    ``every``: keep one snapshot in ``every`` (1: all). Returns the path.
    """
    from jwet.analysis.figures import draw_morphology
    from jwet.analysis.sweepfile import Member, load_run

    m = run if isinstance(run, Member) else load_run(run)
    n = m.n_snapshots()
    if n == 0:
        raise ValueError(f"{m.source} has no snapshots to animate")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    frames = list(range(0, n, every))
    p_star = m.p_star_at_measures()
    times = m.measures["time"]
    fig, ax = plt.subplots(figsize=(4.4, 4.6), dpi=dpi)

    def draw(k):
        ax.clear()
        draw_morphology(ax, m, k)
        ax.set_title(f"θ = {m.contact_angle:g}°, φ0 = {m.phi0:.2f} ({m.regime}): snapshot {k + 1}/{n}\n"
                     f"t = {times[k]:.3g} s, P* = {p_star[k]:.2f}", fontsize=8)
        return []

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return out

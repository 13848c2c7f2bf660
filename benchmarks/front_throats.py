"""The throats of the invasion front over a coupled run: how wide, how many closed, what entry pressure.

The paper explains the convex P_inj(t) of drainage at φ0 = 0.77 (Meng et al. 2020, Fig. 2a) by
the throats round the cavity: "the particles around the cavity are separated (opening up the
throats and decreasing P_cap) during the initial stages of expansion, and then brought closer
together (narrowing the throats and increasing P_cap)". This script measures exactly that on
the snapshots of a run record (``jwet run`` → run.h5, or benchmarks/.cache/run_*.h5):

* the front throats: grain–grain edges between an invaded pore and one that is not;
* their width w = |c_i − c_j| − R_i − R_j, and the fraction that are closed (w ≤ 0: the grains
  touch);
* their entry pressure P*_entry = P/(γ/d) = d (κ + 2|cos θ|·sgn/h): κ the burst curvature of
  an open pair, or the floor law −2 cos θ / w_floor for a touching or nearly touching pair
  (:func:`jwet.flow.throats.throat_curvature`, docs/model.md R4.4); the out-of-plane term −2 cos θ / h;
* next to P*_inj, the largest inlet pressure of the flow steps since the previous snapshot.

Burst only: touch and overlap (cooperative) events can lower a pore's threshold, so the
minimum here is an upper bound on the lowest threshold of the front.

    python benchmarks/front_throats.py RUN.h5 [--name NAME]

Writes benchmarks/results/regimes/front_throats_<name>.json and .png.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import h5py  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from jwet.flow.trapping import INVADED  # noqa: E402
from jwet.network.conductance import bead_floor_aperture  # noqa: E402
from jwet.flow.throats import throat_curvature  # noqa: E402

HERE = Path(__file__).parent
#: γ [N/m] of records written before run.h5 stored it (the paper's; every run so far used it)
PAPER_GAMMA = 13e-3


def front_throats(positions, radii, triangles, states, theta, gap, mean_diameter):
    """Front-throat statistics of one snapshot (see the module docstring).

    Args:
      positions: (N, 2) grain centres [m]; radii: (N,) [m].
      triangles: (P, 3, 2) pore vertex coordinates [m] (grain centres, or ghost points of the
        port and the rim); states: (P,) pore states (:mod:`jwet.flow.trapping`).
    Returns:
      dict of arrays over the front throats: width [m], closed (bool), entry_star, radius_mid [m].
    """
    tree = cKDTree(positions)
    valid = np.isfinite(triangles).all(axis=(1, 2)) & (np.abs(triangles).sum(axis=(1, 2)) > 0)
    dist, idx = tree.query(triangles.reshape(-1, 2))
    idx, is_grain = idx.reshape(-1, 3), dist.reshape(-1, 3) < 1e-9 * mean_diameter
    pores_of_edge = {}
    for p in np.flatnonzero(valid):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            if is_grain[p, a] and is_grain[p, b]:
                pores_of_edge.setdefault(tuple(sorted((idx[p, a], idx[p, b]))), []).append(p)
    invaded = states == INVADED
    pairs = [e for e, ps in pores_of_edge.items() if len(ps) == 2 and invaded[ps[0]] != invaded[ps[1]]]
    if not pairs:
        return {"width": np.zeros(0), "closed": np.zeros(0, bool), "entry_star": np.zeros(0),
                "radius_mid": np.zeros(0)}
    i, j = np.array(pairs).T
    dij = np.linalg.norm(positions[i] - positions[j], axis=1)
    width = dij - radii[i] - radii[j]
    w_floor = np.asarray(bead_floor_aperture(0.5 * (radii[i] + radii[j]), gap))
    closed = width <= 0
    kappa = np.asarray(throat_curvature(dij, radii[i], radii[j], w_floor, theta, closed))
    entry = mean_diameter * (kappa - 2.0 * np.cos(np.radians(theta)) / gap)
    mid = np.linalg.norm(0.5 * (positions[i] + positions[j]), axis=1)
    return {"width": width, "closed": closed, "entry_star": entry, "radius_mid": mid}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run record (HDF5 with snapshots)")
    ap.add_argument("--name", help="name of the outputs (default: the file's stem)")
    args = ap.parse_args(argv)
    name = args.name or Path(args.run).stem
    t0 = time.perf_counter()
    with h5py.File(args.run) as f:
        scene = json.loads(f.attrs["scene"])
        theta = float(f.attrs["contact_angle"])
        phi0 = float(f.attrs["phi0"])
        gamma = float(f.attrs.get("surface_tension", PAPER_GAMMA))   # P* = P/(γ/d), as jwet run reports
        radii = f["grains/radius"][:]
        xs, tris, sts = f["snapshots/positions"][:], f["snapshots/pore_triangles"][:], f["snapshots/pore_states"][:]
        mt = f["measures/time"][:]
        cavity = f["measures/cavity_area"][:] / (np.pi * scene["inner_radius"] ** 2)
        ft, fp = f["flow/time"][:], f["flow/inlet_pressure"][:]
    d, h = scene["mean_diameter"], scene["gap"]
    p_scale = gamma / d
    rows = []
    for k in range(len(mt)):
        s = front_throats(xs[k], radii, tris[k], sts[k], theta, h, d)
        t_prev = mt[k - 1] if k else -np.inf
        sel = (ft > t_prev) & (ft <= mt[k])
        n = int(s["width"].size)
        rows.append({
            "time_s": float(mt[k]), "cavity_area_ratio": float(cavity[k]),
            "p_star_inj_max": float(fp[sel].max() / p_scale) if sel.any() else None,
            "n_front": n,
            "closed_fraction": float(s["closed"].mean()) if n else None,
            "median_open_width_d": float(np.median(s["width"][~s["closed"]]) / d) if (~s["closed"]).any() else None,
            "min_entry_star": float(s["entry_star"].min()) if n else None,
            "median_entry_star": float(np.median(s["entry_star"])) if n else None,
            "front_reach": float(s["radius_mid"].max() / scene["outer_radius"]) if n else None,
        })
    doc = {"benchmark": "front_throats", "date": time.strftime("%Y-%m-%d %H:%M:%S"), "run": str(args.run),
           "scene": scene["name"], "theta": theta, "phi0": phi0, "dtype": "float64",
           "floor_entry_star_mean_pair": float(d * (-2.0 * np.cos(np.radians(theta)) / bead_floor_aperture(0.5 * d, h) - 2 * np.cos(np.radians(theta)) / h)),
           "seconds": time.perf_counter() - t0, "snapshots": rows}
    out = HERE / "results" / "regimes"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"front_throats_{name}.json").write_text(json.dumps(doc, indent=1))

    def col(key):
        return np.array([np.nan if r[key] is None else r[key] for r in rows])
    tm = col("time_s")
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].step(ft, fp / p_scale, where="post", lw=0.6, label="P*_inj (flow steps)")
    ax[0].plot(tm, col("min_entry_star"), "o-", ms=3, label="front: lowest burst entry P*")
    ax[0].plot(tm, col("median_entry_star"), "s-", ms=3, label="front: median entry P*")
    ax[0].axhline(doc["floor_entry_star_mean_pair"], color="k", ls=":", lw=0.8, label="touching pair (floor)")
    ax[0].set_ylabel("P*")
    ax[0].legend(fontsize=7)
    ax[1].plot(tm, col("closed_fraction"), "o-", ms=3, color="C3")
    ax[1].set_ylabel("closed fraction\nof front throats")
    ax[1].set_ylim(-0.05, 1.05)
    ax[2].plot(tm, col("median_open_width_d"), "o-", ms=3, color="C2", label="median open width / d")
    ax[2].plot(tm, col("cavity_area_ratio") / 10, "--", color="C4", label="cavity / (10 port areas)")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(fontsize=7)
    fig.suptitle(f"{scene['name']}: θ = {theta:g}°, φ0 = {phi0:.2f}: the throats of the front", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / f"front_throats_{name}.png", dpi=110)
    print(f"wrote {out / f'front_throats_{name}.json'} and .png ({len(rows)} snapshots, {doc['seconds']:.1f} s)")


if __name__ == "__main__":
    main()

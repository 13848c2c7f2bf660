"""Measures of an invasion pattern: box-counting dimension, front roughness, finger width, trapping.

Host-side numpy (the measures are taken once per saved frame; nothing here is differentiated).
Inputs are the pore centres ``points`` (P, 2) [m], the pore void areas ``areas`` (P,) [m²] and
a boolean ``mask`` (P,) of the pores that belong to the pattern (typically
``state == INVADED``, optionally ``| (state == FRONT)``; padded pores must be masked out).
Arrays may be numpy or JAX. *Which area*: pass the area of each pore's tile (its triangle,
grains included) to measure the region the invading fluid occupies; with void areas the
compactness of a compact cluster reads its porosity 1 − φ instead of 1, and the rasterised
disks leave holes (the box-counting fit range starts above them, see below).

Box counting (:func:`box_counting_dimension`)
    Each selected pore is *rasterised as a disk of its equivalent radius* r_eq = √(A/π) on a
    ``grid × grid`` pixel image (default 512²) of the pattern's bounding square (side L, pixel
    h = L/grid); the pixel holding the pore centre is always set, so pores smaller than a pixel
    still count. With ``areas=None`` only the centre pixels are set. N(ε) is the number of
    boxes of side ε that hold a set pixel, minimised over 3 × 3 shifts of the box grid by
    thirds of ε (the box-counting dimension is defined with the fewest covering boxes; the
    shifts also remove most of the dependence on where the pattern sits on the grid). D is the
    least-squares slope of log N against log(1/ε).

    Fit range (default): ε in √2 steps from ε_max = L/8 down to ε_min = max(2 s, 4 h), with s
    the pattern's element size: the larger of the median nearest-neighbour spacing of the
    selected pore centres and their median equivalent diameter 2 r_eq. Pores are grain-sized,
    so ε_min is a couple of grain diameters: below it a box sees single pores and the holes
    between their equivalent disks. Above L/8 the count is dominated by the partly covered
    boxes on the outline. At least 3 box sizes are required.

    Known bias: a finite compact pattern has N(ε) ≈ π(R/ε)² + O(R/ε) (the outline boxes), so
    a filled disk of radius ≈ 90 pore spacings (the paper's cell) reads D ≈ 1.92, not 2;
    straight lines read 0.98–1.0; the Sierpinski gasket (1.585) reads 1.56–1.65 depending on
    its orientation (lacunarity). Compare dimensions measured over the same range only.

Front roughness (:func:`front_roughness`)
    r_i = |x_i − c| + r_eq,i is the outer reach of invaded pore i about the cell centre c;
    r_max = max(R_in, max_i r_i). *Compactness* = (Σ_i A_i + π R_in²) / (π r_max²): the invaded
    area (the port counts as invaded) over the disk reaching the farthest invaded point; 1 for
    a compact disk, ≪ 1 for fingers. The *front radius* of each of ``n_sectors`` equal angular
    sectors is the largest r_i of the invaded pores whose centres lie in it (R_in where there
    is none); its coefficient of variation std/mean measures the front's angular roughness.

Finger width (:func:`finger_width`)
    Rings about the centre, of width Δr (default two element sizes s), from 2 R_in (past the
    port and its cavity) to 0.8 of the pattern's reach (short of the tips). In ring k the
    invaded area A_k is the sum of the selected pores' areas whose centres lie in it, and the
    number of fingers n_k is the number of separate runs of invaded angular bins (bins of
    arc s at the ring's mid radius; a single empty bin between invaded ones is a hole, not a
    gap). The ring's width w_k = A_k / (Δr n_k) is the invaded area per finger per unit of
    radius: the mean width of radial fingers, and 2πr for a ring invaded all round (n_k
    counts no gap, w_k = 2πr). The width is the median of w_k over the rings holding
    invaded pores. Oblique or branching fingers read wider (a finger crossing a ring at an
    angle α covers Δr/cos α of it). Three straight radial fingers 2, 4, 8 and 16 pore
    spacings wide on a jittered lattice read 2.06, 4.05, 8.04 and 16.2 spacings (tests).

Trapping (:func:`trapped_fraction`)
    trapped / (invaded + trapped) pores, with the pore states of :mod:`jwet.flow.trapping`.
    Trapped clusters are always behind the front (they are enclosed by invading fluid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jwet.flow.trapping import INVADED, TRAPPED

#: Default fit range, in units of the element size s (lower) and of the extent L (upper).
MIN_BOX_ELEMENTS = 2.0
MAX_BOX_FRACTION = 1.0 / 8.0
MIN_BOX_PIXELS = 4.0  # smaller boxes resolve the raster rather than the pattern
_VECTOR_STENCIL_MAX = 12  # half-width (pixels) up to which disks are rasterised together


def _selected(points, areas, mask):
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points must be (P, 2), got shape {points.shape}")
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != points.shape[:1]:
        raise ValueError(f"mask must be ({points.shape[0]},), got shape {mask.shape}")
    pts = points[mask]
    if areas is None:
        r_eq = np.zeros(len(pts))
    else:
        areas = np.asarray(areas, dtype=float)
        if areas.shape != mask.shape:
            raise ValueError(f"areas must be ({mask.shape[0]},), got shape {areas.shape}")
        a = areas[mask]
        if np.any(~np.isfinite(a)) or np.any(a < 0):
            raise ValueError("pore areas must be finite and non-negative")
        r_eq = np.sqrt(a / math.pi)
    if np.any(~np.isfinite(pts)):
        raise ValueError("pore centres must be finite")
    return pts, r_eq


def rasterise(pts, r_eq, grid=512):
    """Occupancy image (grid, grid) bool of disks (pts, r_eq), and (origin, pixel size).

    The image covers the bounding square of the disks (origin at its lower-left corner);
    pixel (i, j) has its centre at origin + (i + ½, j + ½) h. A pixel is set when its centre
    lies in a disk, and the pixel of every disk's centre is set.
    """
    lo = np.min(pts - r_eq[:, None], axis=0)
    hi = np.max(pts + r_eq[:, None], axis=0)
    side = float(np.max(hi - lo))
    if not side > 0:
        raise ValueError("the pattern has no extent (a single point)")
    side *= 1.0 + 1e-9
    h = side / grid
    img = np.zeros((grid, grid), dtype=bool)
    centre_px = np.clip(np.floor((pts - lo) / h).astype(np.int64), 0, grid - 1)
    img[centre_px[:, 0], centre_px[:, 1]] = True
    half = np.ceil(r_eq / h).astype(np.int64)
    small = (half > 0) & (half <= _VECTOR_STENCIL_MAX)
    if np.any(small):
        k = int(half[small].max())
        off = np.arange(-k, k + 1)
        oi, oj = np.meshgrid(off, off, indexing="ij")
        ci = centre_px[small, 0, None, None] + oi
        cj = centre_px[small, 1, None, None] + oj
        dx = lo[0] + (ci + 0.5) * h - pts[small, 0, None, None]
        dy = lo[1] + (cj + 0.5) * h - pts[small, 1, None, None]
        inside = (dx * dx + dy * dy <= r_eq[small, None, None] ** 2)
        inside &= (ci >= 0) & (ci < grid) & (cj >= 0) & (cj < grid)
        img[ci[inside], cj[inside]] = True
    for p in np.nonzero(half > _VECTOR_STENCIL_MAX)[0]:  # big pores (e.g. a cavity), one by one
        i0, i1 = max(centre_px[p, 0] - half[p], 0), min(centre_px[p, 0] + half[p] + 1, grid)
        j0, j1 = max(centre_px[p, 1] - half[p], 0), min(centre_px[p, 1] + half[p] + 1, grid)
        xi = lo[0] + (np.arange(i0, i1) + 0.5) * h - pts[p, 0]
        yj = lo[1] + (np.arange(j0, j1) + 0.5) * h - pts[p, 1]
        img[i0:i1, j0:j1] |= xi[:, None] ** 2 + yj[None, :] ** 2 <= r_eq[p] ** 2
    return img, (lo, h)


def element_size(pts, r_eq):
    """max(median equivalent diameter 2 r_eq, median nearest-neighbour centre spacing)."""
    from scipy.spatial import cKDTree

    spacing = 0.0
    if len(pts) >= 2:
        dist, _ = cKDTree(pts).query(pts, k=2)
        spacing = float(np.median(dist[:, 1]))
    return max(spacing, float(np.median(2.0 * r_eq)) if len(r_eq) else 0.0)


def box_counts(img, h, box_sizes, n_offsets=3, reduce="min"):
    """N(ε): boxes of side ε [m] holding a set pixel, over shifted box grids.

    For each ε the box grid is shifted by (a/n, b/n) ε, a, b = 0 … n−1 (``n_offsets``), and
    the counts are reduced by ``reduce`` ("min": the fewest boxes that cover the pattern, as
    in the definition of the box-counting dimension; "mean"; or "none" for the unshifted grid).
    Shifting removes most of the dependence on how the pattern happens to sit on the grid.
    """
    ii, jj = np.nonzero(img)
    ci, cj = ii + 0.5, jj + 0.5
    counts = []
    shifts = [0.0] if reduce == "none" else np.arange(n_offsets) / n_offsets
    for eps in box_sizes:
        q = eps / h  # box side in pixels (need not be an integer)
        nb = math.ceil(img.shape[0] / q) + 2
        per_shift = []
        for a in shifts:
            bi = np.floor(ci / q + a).astype(np.int64)
            for b in shifts:
                bj = np.floor(cj / q + b).astype(np.int64)
                occ = np.zeros((nb, nb), dtype=bool)
                occ[bi, bj] = True
                per_shift.append(int(occ.sum()))
        counts.append(np.mean(per_shift) if reduce == "mean" else min(per_shift))
    return np.asarray(counts, dtype=float)


def box_counting_dimension(points, areas, mask, box_sizes=None, *, grid=512,
                           min_box=None, max_box=None, n_offsets=3, reduce="min"):
    """Box-counting dimension of the pattern of the masked pores.

    Args:
      points: (P, 2) pore centres [m].
      areas: (P,) pore void areas [m²] (each pore is rasterised as a disk of radius √(A/π)),
        or None to count pore centres only.
      mask: (P,) bool, the pores of the pattern.
      box_sizes: box sides ε [m] to fit over; default: √2 steps over [min_box, max_box].
      grid: pixels per side of the raster (a power of two).
      min_box, max_box: override the ends of the default fit range [2 s, L/8] (module
        docstring); min_box is raised to 4 pixels.
      n_offsets, reduce: box-grid shifts per axis and how counts over them are reduced
        ("min", "mean" or "none"), see :func:`box_counts`.

    Returns:
      (D, sizes, counts): the fitted slope of log N(ε) vs log(1/ε), the box sides [m] and the
      box counts used in the fit.

    Raises:
      ValueError: fewer than 2 pores, a grid that is not a power of two, or fewer than three
      box sizes in the fit range.
    """
    if grid < 8 or grid & (grid - 1):
        raise ValueError(f"grid must be a power of two >= 8, got {grid}")
    pts, r_eq = _selected(points, areas, mask)
    if len(pts) < 2:
        raise ValueError(f"the pattern needs at least 2 pores, got {len(pts)}")
    img, (_, h) = rasterise(pts, r_eq, grid)
    side = grid * h
    if box_sizes is None:
        lo_box = MIN_BOX_ELEMENTS * element_size(pts, r_eq) if min_box is None else min_box
        hi_box = MAX_BOX_FRACTION * side if max_box is None else max_box
        lo_box = max(lo_box, MIN_BOX_PIXELS * h)
        if not hi_box > lo_box:
            sizes = np.zeros(0)
        else:  # √2 steps from the upper end down, so the range is covered evenly
            n = math.floor(2.0 * math.log2(hi_box / lo_box) + 1e-9) + 1
            sizes = hi_box * 2.0 ** (-0.5 * np.arange(n))[::-1]
    else:
        sizes = np.sort(np.asarray(box_sizes, dtype=float))
        if np.any(~(sizes > 0)):
            raise ValueError("box sizes must be positive")
    if len(sizes) < 3:
        raise ValueError(
            f"only {len(sizes)} box sizes in the fit range (pixel {h:.3g} m, extent {side:.3g} m); "
            "use a finer grid, a wider min_box/max_box, or explicit box_sizes")
    counts = box_counts(img, h, sizes, n_offsets, reduce)
    slope, _ = np.polyfit(np.log(1.0 / sizes), np.log(counts), 1)
    return float(slope), sizes, counts


@dataclass(frozen=True)
class FrontStats:
    """Radial extent of an invaded cluster (lengths in metres).

    Attributes:
      r_max: farthest reach of invading fluid from the centre, ≥ R_in.
      rim_fraction: r_max / R_out (≥ 1 − a pore size at breakthrough).
      compactness: (invaded area + π R_in²) / (π r_max²); 1 for a compact disk.
      front_radius_mean, front_radius_std: mean and std of the sector front radii.
      front_cv: front_radius_std / front_radius_mean.
      sector_radius: (n_sectors,) front radius of each angular sector.
    """

    r_max: float
    rim_fraction: float
    compactness: float
    front_radius_mean: float
    front_radius_std: float
    front_cv: float
    sector_radius: np.ndarray


def front_roughness(points, areas, mask, r_in, r_out, *, centre=(0.0, 0.0), n_sectors=32):
    """Compactness and angular roughness of the invaded cluster (module docstring).

    An empty mask gives the port alone: r_max = R_in, compactness 1, front_cv 0.
    """
    if areas is None:
        raise ValueError("front_roughness needs the pore areas")
    if not (0 < r_in < r_out):
        raise ValueError(f"need 0 < r_in < r_out, got {r_in}, {r_out}")
    if n_sectors < 2:
        raise ValueError("n_sectors must be >= 2")
    pts, r_eq = _selected(points, areas, mask)
    rel = pts - np.asarray(centre, dtype=float)
    reach = np.hypot(rel[:, 0], rel[:, 1]) + r_eq
    r_max = float(max(r_in, reach.max(initial=0.0)))
    invaded_area = float(np.sum(math.pi * r_eq**2)) + math.pi * r_in**2
    compactness = invaded_area / (math.pi * r_max**2)
    theta = np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * math.pi)
    sector = np.minimum((theta / (2 * math.pi) * n_sectors).astype(np.int64), n_sectors - 1)
    sector_radius = np.full(n_sectors, float(r_in))
    np.maximum.at(sector_radius, sector, reach)
    mean = float(sector_radius.mean())
    std = float(sector_radius.std())
    return FrontStats(r_max=r_max, rim_fraction=r_max / r_out, compactness=compactness,
                      front_radius_mean=mean, front_radius_std=std, front_cv=std / mean,
                      sector_radius=sector_radius)


def finger_width(points, areas, mask, r_in, *, centre=(0.0, 0.0), ring_width=None, inner=2.0, outer=0.8):
    """Mean width of the invading fingers [m] (module docstring, "Finger width"), or NaN
    when the pattern is too short to have rings (fewer than 2 between its bounds).

    Rings of width ``ring_width`` (default: 2 element sizes) from ``inner`` R_in to
    ``outer`` × the pattern's reach; per ring, w_k = A_k / (Δr n_k), the invaded area over
    the ring width and the number of separate fingers crossing it; the median over rings.
    """
    if areas is None:
        raise ValueError("finger_width needs the pore areas")
    if not r_in > 0:
        raise ValueError(f"need r_in > 0, got {r_in}")
    pts, r_eq = _selected(points, areas, mask)
    if len(pts) < 2:
        return math.nan
    a = math.pi * r_eq**2
    s = element_size(pts, r_eq)
    dr = 2.0 * s if ring_width is None else float(ring_width)
    if not dr > 0:
        raise ValueError("ring_width must be positive")
    rel = pts - np.asarray(centre, dtype=float)
    r = np.hypot(rel[:, 0], rel[:, 1])
    theta = np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * math.pi)
    r_lo, r_hi = inner * r_in, outer * float(np.max(r + r_eq))
    n_rings = int((r_hi - r_lo) // dr)
    if n_rings < 2:
        return math.nan
    widths = []
    for k in range(n_rings):
        sel = (r >= r_lo + k * dr) & (r < r_lo + (k + 1) * dr)
        if not np.any(sel):
            continue
        r_mid = r_lo + (k + 0.5) * dr
        n_bins = max(int(2 * math.pi * r_mid / s), 3)
        occupied = np.zeros(n_bins, bool)
        occupied[np.minimum((theta[sel] / (2 * math.pi) * n_bins).astype(np.int64), n_bins - 1)] = True
        # a single empty bin between two occupied ones is a hole in a finger, not a gap
        holes = ~occupied & np.roll(occupied, 1) & np.roll(occupied, -1)
        occupied |= holes
        starts = int(np.sum(occupied & ~np.roll(occupied, 1)))
        if starts == 0:          # the whole ring is invaded: one "finger" as wide as the ring
            widths.append(2 * math.pi * r_mid)
            continue
        widths.append(float(a[sel].sum()) / (dr * starts))
    return float(np.median(widths)) if widths else math.nan


def trapped_fraction(state, valid=None):
    """Trapped / (invaded + trapped) pores; NaN where neither exists.

    Args:
      state: (..., P) pore states (0 defending, 1 front, 2 invaded, 3 trapped).
      valid: optional (..., P) bool mask of real (unpadded) pores.

    Returns:
      A float (or an array over the leading axes).
    """
    state = np.asarray(state)
    ok = np.ones(state.shape, bool) if valid is None else np.asarray(valid, dtype=bool)
    trapped = np.sum((state == TRAPPED) & ok, axis=-1)
    invaded = np.sum((state == INVADED) & ok, axis=-1)
    total = trapped + invaded
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(total > 0, trapped / np.maximum(total, 1), np.nan)
    return float(frac) if frac.ndim == 0 else frac

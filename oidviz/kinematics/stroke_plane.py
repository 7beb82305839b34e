"""The stroke-plane fit: a moving-window least-squares plane through the wing hinge.

Sect 4.2 of Faruque et al. 2018 (Biol Cybern 112:165): "a least squares planar fit to a
moving time window with the length of a single wingstroke", the stroke-plane angle ``beta``
from the arctangent of its normal (:func:`fit_stroke_plane`), and the convention-free stroke
angle within a plane (:func:`in_plane_angle`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oidviz.kinematics.conventions import BETA_DEFAULT, stroke_plane_normal
from oidviz.kinematics.series import _check_fs, _valid_mask

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["StrokePlaneFit", "fit_stroke_plane", "in_plane_angle"]


@dataclass(frozen=True)
class StrokePlaneFit:
    """Moving-window stroke-plane fit of one wing.

    Attributes
    ----------
    normal : ndarray, shape (N, 3)
        Unit normal of the fitted plane in the input frame, oriented towards ``n_ref``.
    beta : ndarray, shape (N,)
        Stroke-plane angle ``atan2(-n_x, n_z)``, rad (this module's convention).
    coverage : ndarray, shape (N,)
        Fraction of the window covered by valid frames.
    planarity : ndarray, shape (N,)
        RMS distance of the window's tip path from the plane (unit tip vectors: ~ the RMS
        out-of-plane angle, rad).
    sweep : ndarray, shape (N,)
        ``sqrt(2 lambda_mid)``: the in-plane spread of the tip path across the stroke (~ the
        sine of the stroke amplitude for a sinusoidal stroke). A wing that does not sweep
        defines no plane; windows with ``sweep < sin(min_amplitude)`` are NaN.
    window_frames : float
        Window length in (fractional) frames.
    """

    normal: np.ndarray = field(repr=False)
    beta: np.ndarray = field(repr=False)
    coverage: np.ndarray = field(repr=False)
    planarity: np.ndarray = field(repr=False)
    sweep: np.ndarray = field(repr=False)
    window_frames: float


_BLOCK = 16384
_THREADED_MIN_FRAMES = 50_000  # below this, thread start-up costs more than it saves


def _smallest_eigvec(s, inv, through_hinge, n_ref, iterations):
    """Smallest eigenvector (oriented towards ``n_ref``) and the two smallest eigenvalues of
    the window moment matrices in ``s`` (rows xx, xy, xz, yy, yz, zz[, x, y, z]) / weight."""
    cxx, cxy, cxz, cyy, cyz, czz = (s[j] * inv for j in range(6))
    if not through_hinge:
        mx, my, mz = (s[j] * inv for j in range(6, 9))
        cxx, cxy, cxz = cxx - mx * mx, cxy - mx * my, cxz - mx * mz
        cyy, cyz, czz = cyy - my * my, cyz - my * mz, czz - mz * mz

    # adjugate = det(C) C^-1: its dominant eigenvector is C's smallest (exact for rank 2).
    # Two plain inverse-iteration steps from n_ref, then Rayleigh-quotient-shifted steps with
    # adj(C - sigma I), which converge cubically (a plain step only gains lambda_min/lambda_mid,
    # slow for a small stroke amplitude with a large deviation).
    def adjugate(sig):
        dxx, dyy, dzz = cxx - sig, cyy - sig, czz - sig
        return (
            dyy * dzz - cyz * cyz,
            dxx * dzz - cxz * cxz,
            dxx * dyy - cxy * cxy,
            cxz * cyz - cxy * dzz,
            cxy * cyz - dyy * cxz,
            cxy * cxz - dxx * cyz,
        )

    def quad(axx, ayy, azz, axy, axz, ayz, vx, vy, vz):
        return (
            axx * vx * vx + ayy * vy * vy + azz * vz * vz
            + 2 * (axy * vx * vy + axz * vx * vz + ayz * vy * vz)
        )  # fmt: skip

    a0 = adjugate(0.0)
    vx, vy, vz = float(n_ref[0]), float(n_ref[1]), float(n_ref[2])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore"):
        for it in range(max(1, int(iterations))):
            if it >= 2:
                bxx, byy, bzz, bxy, bxz, byz = adjugate(
                    quad(cxx, cyy, czz, cxy, cxz, cyz, vx, vy, vz)
                )
            else:
                bxx, byy, bzz, bxy, bxz, byz = a0
            vx, vy, vz = (
                bxx * vx + bxy * vy + bxz * vz,
                bxy * vx + byy * vy + byz * vz,
                bxz * vx + byz * vy + bzz * vz,
            )
            nv = 1.0 / np.sqrt(vx * vx + vy * vy + vz * vz)
            vx, vy, vz = vx * nv, vy * nv, vz * nv
        flip = np.where(vx * n_ref[0] + vy * n_ref[1] + vz * n_ref[2] < 0, -1.0, 1.0)
        vx, vy, vz = vx * flip, vy * flip, vz * flip
        lam_min = quad(cxx, cyy, czz, cxy, cxz, cyz, vx, vy, vz)
        # the other two eigenvalues: sum = trace - lam_min, product = v' adj(C) v
        ssum = cxx + cyy + czz - lam_min
        prod = quad(*a0, vx, vy, vz)
        lam_mid = 0.5 * (ssum - np.sqrt(np.maximum(ssum * ssum - 4 * prod, 0.0)))
    return np.column_stack([vx, vy, vz]), (lam_min, lam_mid)


def fit_stroke_plane(
    tip: ArrayLike,
    fs: float,
    f_wingbeat: float,
    valid: ArrayLike | None = None,
    *,
    periods: float = 1.0,
    n_ref: ArrayLike | None = None,
    through_hinge: bool = True,
    min_coverage: float = 0.75,
    min_amplitude: float = float(np.deg2rad(15.0)),
    iterations: int = 4,
) -> StrokePlaneFit:
    """Least-squares plane fitted to the wing-tip path over a centred moving window.

    Parameters
    ----------
    tip : array_like, shape (N, 3)
        Wing-tip (span) unit vectors relative to the hinge, one per frame, e.g.
        :func:`wing_tip_body` (body frame: ``x_b`` forward, ``y_b`` left, ``z_b`` dorsal).
        Non-finite rows count as invalid.
    fs, f_wingbeat : float
        Frame rate and wingbeat frequency, Hz; the window is ``periods / f_wingbeat`` long
        (one wingstroke in the paper), fractional frames included exactly.
    valid : array_like of bool, shape (N,), optional
        Invalid frames get zero weight; default all frames valid.
    periods : float
        Window length in wingbeat periods (default 1, the paper's single wingstroke).
    n_ref : array_like, shape (3,), optional
        Reference normal that starts the iteration and orients the result; default
        ``stroke_plane_normal(BETA_DEFAULT)``.
    through_hinge : bool
        True (default): the plane passes through the hinge (the origin of ``tip``), i.e. the
        smallest eigenvector of the second-moment matrix. A plane through the path's centroid
        (False) can lock onto the arc's sagitta instead of the deviation when the stroke
        amplitude is small, so it is offered only for comparison.
    min_coverage : float
        Windows with less valid coverage are NaN.
    min_amplitude : float
        Windows whose tip path sweeps less than about this stroke amplitude (rad; see
        ``StrokePlaneFit.sweep``) are NaN: a (nearly) still wing, e.g. before take-off, has no
        stroke plane, and a plane fitted to its jitter would invent reversals downstream.
    iterations : int
        Eigenvector steps: two inverse-iteration steps via the adjugate (exact in one step for a
        noise-free planar path), the rest Rayleigh-quotient shifted (cubic convergence).

    Returns
    -------
    StrokePlaneFit
        Per-frame unit normal (in the frame of ``tip``, oriented towards ``n_ref``),
        stroke-plane angle ``beta`` (rad), window coverage, planarity and sweep; NaN on
        frames whose window is under-covered or does not sweep.

    Raises
    ------
    ValueError
        If ``tip`` is not ``(N, 3)``, or ``fs`` or ``f_wingbeat`` is not positive.

    Notes
    -----
    O(N): the window sums of ``w``, ``w p`` and ``w p p^T`` come from cumulative integrals
    (:func:`oidviz.filters.centred_window_integral_rows`), not a loop over windows, and the smallest
    eigenvector of every 3x3 matrix is found by a few vectorised inverse-iteration steps
    (``np.linalg.eigh`` on 459,303 stacked matrices alone takes ~0.5 s per wing here).

    References
    ----------
    Faruque et al. 2018, Sect 4.2 (least-squares planar fit over a moving one-wingstroke
    window; beta from the arctangent of the fitted normal).
    """
    from oidviz.filters import centred_window_integral_rows

    fs = _check_fs(fs)
    p = np.asarray(tip, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"tip: expected shape (N, 3), got {p.shape}")
    n = p.shape[0]
    if not (f_wingbeat > 0):
        raise ValueError(f"f_wingbeat: expected a positive frequency in Hz, got {f_wingbeat}")
    valid = _valid_mask(valid, n) & np.all(np.isfinite(p), axis=1)
    n_ref = stroke_plane_normal(BETA_DEFAULT) if n_ref is None else np.asarray(n_ref, float)
    n_ref = n_ref / np.linalg.norm(n_ref)
    all_valid = bool(np.all(valid))
    win = periods * fs / f_wingbeat
    half = win / 2
    m = int(np.ceil(half)) + 1
    pt = np.ascontiguousarray((np.where(valid[:, None], p, 0.0) if not all_valid else p).T)
    wt = valid.astype(float)
    n_ch = 6 + (0 if through_hinge else 3) + (0 if all_valid else 1)
    v = np.empty((n, 3))
    lam = np.empty((2, n))
    sw = np.empty(n)
    # Streamed in cache-sized blocks with a halo of one half window: the window sums of a block
    # only need the samples within +-half of it (differences of a local cumulative sum), and
    # the per-frame 3x3 eigen-work then runs on cache-resident data. Same result as whole-array
    # processing, at a fraction of the memory traffic.
    for c0 in range(0, n, _BLOCK):
        c1 = min(n, c0 + _BLOCK)
        h0, h1 = max(0, c0 - m), min(n, c1 + m)
        x, y, z = pt[0, h0:h1], pt[1, h0:h1], pt[2, h0:h1]
        chans = np.empty((n_ch, h1 - h0))
        np.multiply(x, x, out=chans[0])
        np.multiply(x, y, out=chans[1])
        np.multiply(x, z, out=chans[2])
        np.multiply(y, y, out=chans[3])
        np.multiply(y, z, out=chans[4])
        np.multiply(z, z, out=chans[5])
        if not through_hinge:
            chans[6:9] = pt[:, h0:h1]
        if not all_valid:
            chans[-1] = wt[h0:h1]
        s_blk = centred_window_integral_rows(chans, half)[:, c0 - h0 : c1 - h0]
        if all_valid:
            pos = np.arange(c0, c1, dtype=float)
            sw[c0:c1] = np.minimum(pos + half, n - 1) - np.maximum(pos - half, 0)
        else:
            sw[c0:c1] = s_blk[-1]
        ok_b = (sw[c0:c1] / win >= min_coverage) & (sw[c0:c1] > 1e-12)
        inv = 1.0 / np.where(ok_b, sw[c0:c1], np.inf)
        v[c0:c1], lam[:, c0:c1] = _smallest_eigvec(s_blk, inv, through_hinge, n_ref, iterations)
    coverage = sw / win
    ok = (coverage >= min_coverage) & np.isfinite(sw) & (sw > 1e-12)
    lam_min, lam_mid = lam
    sweep = np.sqrt(np.maximum(2 * lam_mid, 0.0))
    good = ok & np.all(np.isfinite(v), axis=1)
    good &= sweep >= np.sin(min_amplitude)
    v[~good] = np.nan
    sweep[~ok] = np.nan
    planarity = np.where(good, np.sqrt(np.maximum(lam_min, 0.0)), np.nan)
    beta = np.arctan2(-v[:, 0], v[:, 2])
    return StrokePlaneFit(
        normal=v,
        beta=beta,
        coverage=coverage,
        planarity=planarity,
        sweep=sweep,
        window_frames=float(win),
    )


def in_plane_angle(tip: ArrayLike, normal: ArrayLike, ref: ArrayLike | None = None) -> np.ndarray:
    """Angle of the tip within a (fitted) plane, rad, shape (N,): convention-free stroke angle.

    ``atan2(tip . e2, tip . e1)`` with ``e1`` the unit projection of ``ref`` (default: the
    mean tip direction over the valid frames) onto each frame's plane and ``e2 = n x e1``. Its
    peak-to-peak is the stroke amplitude in that plane whatever the wing-frame convention.

    Parameters
    ----------
    tip : array_like, shape (N, 3)
        Wing-tip vectors relative to the hinge (any length; only the direction matters);
        NaN rows give NaN.
    normal : array_like, shape (N, 3) or (3,)
        Unit plane normal per frame (e.g. :attr:`StrokePlaneFit.normal`, same frame as
        ``tip``) or one normal for all frames; NaN normals give NaN.
    ref : array_like, shape (3,) or (N, 3), optional
        Direction of zero angle before projection onto the plane; default the NaN-ignoring
        mean of ``tip``.

    Returns
    -------
    ndarray, shape (N,)
        Angle in ``(-pi, pi]``, rad, measured from ``e1`` towards ``e2 = n x e1``
        (counter-clockwise seen from the side the normal points to).
    """
    p = np.asarray(tip, dtype=float)
    nrm = np.asarray(normal, dtype=float)
    if ref is None:
        ref = np.nanmean(p, axis=0)
    ref = np.asarray(ref, dtype=float)
    e1 = ref - np.sum(ref * nrm, axis=-1, keepdims=True) * nrm
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(nrm, e1)
    return np.arctan2(np.sum(p * e2, axis=-1), np.sum(p * e1, axis=-1))

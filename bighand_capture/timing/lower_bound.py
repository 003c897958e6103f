"""Online clock lines: device time -> host arrival time, fitted as a lower bound (not least squares).

Every observation of a stream is a pair (device time x, host arrival time y) with
``y = a + (1 + b) * x + floor + jitter``, jitter >= 0. A least-squares fit of y on x is biased by the
*mean* latency (floor + mean jitter) and by every burst of late reads; the lower envelope of the points
is biased only by the constant floor, which is configuration (see DESIGN.md section 5). The estimator
here is the classic minimum-delay / convex-hull one (Moon, Skelly, Towsley 1999; Zhang et al. 2002):
among all lines lying below every point of the window, take the one that minimises the sum of
vertical distances, which is the supporting line of the lower convex hull at the window's mean x.

Why hand-written: no library provides an online, sliding-window lower-hull fit; scipy's ConvexHull
(qhull) computes full hulls of static sets and costs ~100 us per call, while the window here is a few
hundred per-bin minima maintained incrementally.

Cost model: points are reduced to one minimum per bin (default 100 ms of device time) so that the hull is
recomputed at most once per bin over ``window_ns / bin_ns`` points; the per-point path is a handful of
float operations. Everything is deterministic: the same sequence of ``add`` calls gives bit-identical
results (replay depends on it).

Sparse streams (``fit="envelope_mle"``, the camera's default): at 60 points/s the hull of a short
window lies well above the floor when the jitter density vanishes at zero (gamma-like jitter: few
points land near the floor), and the hull edge's slope is then a noisy drift estimate, extrapolated
over half a window to the newest frame. The envelope fit refines the hull line by maximum likelihood
over the window's raw points, modelling the excess above the floor as gamma with a fitted shape
k >= 1 (scale profiled out). k = 1 (exponential jitter) is exactly the hull line (the LP); k > 1
uses every point, not only the extremes, and places the line below the envelope by the gap the
shape implies, so offset and drift errors fall (bench/timing_accuracy.py, camera p99 under gamma
jitter, seeds 1/2/3: 21.6/25.9/32.5 us with the hull -> 8.9/21.7/17.5 us). The per-bin hull stays
the tracker's fit (720 points/s: 0.1-10.5 us already) and the refinement's starting line. The cost
is ~10 ms of CPU per refit over a 60 s window of 3600 frames, once per bin. The result is still a lower bound
of every window point (the likelihood is -inf on or above one). scipy's Nelder-Mead solves the
3-parameter problem (deterministic); a failed or implausible fit keeps the hull line and is counted
in ``mle_fallbacks``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.special import gammaln

__all__ = ["FITS", "ClockStatus", "LeastSquaresLine", "LowerBoundLine"]

#: line fits of :class:`LowerBoundLine`: "hull" (minimum-delay hull support line over per-bin minima)
#: and "envelope_mle" (the hull line refined by a gamma-excess likelihood over the raw window points)
FITS = ("hull", "envelope_mle")


@dataclass(frozen=True, slots=True)
class ClockStatus:
    """What a clock model reports about itself (for the status CLI and for annotation quality).

    ``offset_ns`` is capture time minus device time at the newest observation (host - device, after
    the configured latency); ``drift_ppm`` the fitted rate difference of the device clock against the
    host clock; ``uncertainty_ns`` a scale of the capture-time error (the median excess of the
    per-bin minimum delays above the fitted line; the line's own error is normally well below it);
    ``locked`` is True once the window spans enough time for a trusted drift estimate.
    """

    offset_ns: int
    drift_ppm: float
    uncertainty_ns: float
    locked: bool
    points: int  # observations fed since the model was created
    segments: int  # number of re-seeds (device resets + clock jumps) + 1
    jumps: int  # clock jumps detected (arrival inconsistent with the line by more than the threshold)


def _lower_hull(xs: list[float], rs: list[float], start: int = 0, stop: int | None = None,
                hull: list[int] | None = None) -> list[int]:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain, lower half).

    ``start``/``stop``: only the points in that index range; ``hull``: a chain to continue (the hull of
    the points before ``start``, extended in place by the points from ``start`` on)."""
    hull = [] if hull is None else hull
    for i in range(start, len(xs) if stop is None else stop):
        xi = xs[i]
        ri = rs[i]
        while len(hull) >= 2:
            o = hull[-2]
            a = hull[-1]
            # cross((a - o), (i - o)) <= 0 -> a is not strictly below the segment o-i: drop it
            if (xs[a] - xs[o]) * (ri - rs[o]) - (rs[a] - rs[o]) * (xi - xs[o]) <= 0.0:
                hull.pop()
            else:
                break
        hull.append(i)
    return hull


class _LineReadout:
    """The read-out both lines share: r(x) = c + b * x on top of the segment origin (x0, y0).

    Subclasses keep ``_seeded``, ``_x0`` (device-time origin), ``_y0`` (int host-time origin), ``_c``
    (offset, ns) and ``_b`` (drift, dimensionless).
    """

    _seeded: bool
    _x0: float
    _y0: int
    _c: float
    _b: float

    @property
    def seeded(self) -> bool:
        """True once the current segment has an observation."""
        return self._seeded

    @property
    def drift_ppm(self) -> float:
        """Fitted drift of the device clock against the host clock, ppm."""
        return self._b * 1e6

    def predict(self, x_ns: float) -> float:
        """Host time (float ns) of the line at device time ``x_ns``; the segment must be seeded."""
        xs = x_ns - self._x0
        return float(self._y0) + xs + self._c + self._b * xs

    def predict_offset_ns(self, x_ns: float) -> float:
        """``predict(x) - y0`` without adding the (large) host origin: keeps full float precision."""
        xs = x_ns - self._x0
        return xs + self._c + self._b * xs

    @property
    def y0_ns(self) -> int:
        """Host-time origin of the current segment (int ns)."""
        return self._y0

    @property
    def x0_ns(self) -> float:
        """Device-time origin of the current segment."""
        return self._x0


class LowerBoundLine(_LineReadout):
    """Sliding-window minimum-delay line with drift, fitted online.

    Feed observations with :meth:`add` in (roughly) increasing device time; read the line with
    :meth:`predict`. The line is kept below every observation of the window: an observation found
    below it lowers the offset at once (the line is a bound), so the estimate never lags a drop of the
    floor. Observations far from the line are clock jumps: far below (``jump_threshold_ns``) re-seeds at
    once, far above for longer than ``jump_confirm_ns`` of host time re-seeds too (a burst of late reads
    is shorter than that and only costs nothing, since the line ignores points above it).

    Parameters: ``window_ns`` device-time span of the fit (default 40 s: drift of a crystal changes over minutes); ``bin_ns`` device-time span reduced to one
    minimum; ``lock_span_ns`` span needed before ``locked`` (after a re-seed with a known drift,
    ``relock_span_ns``); ``max_drift_ppm`` plausibility limit of the fitted drift (a fit beyond it is
    ignored and counted in ``implausible_fits``); ``fit`` one of :data:`FITS` (see the module doc;
    "envelope_mle" keeps up to ``max_points`` raw observations of the window, oldest dropped first).
    """

    #: envelope fit: shape range of the gamma excess model (k = 1 is the exponential / LP case)
    MLE_SHAPE_RANGE: tuple[float, float] = (1.0, 8.0)
    #: envelope fit: fewest window points and shortest span (ns) before the refinement is used
    MLE_MIN_POINTS: int = 120
    MLE_MIN_SPAN_NS: float = 2e9

    #: a locked line lowered by more than this (ns) at once is an offset step, not a new minimum: a
    #: locked line's error is ~1-20 us, so 100 us is well clear of ordinary new minima
    STEP_NS: float = 100_000.0

    def __init__(
        self,
        *,
        window_ns: int = 40_000_000_000,
        bin_ns: int = 100_000_000,
        lock_span_ns: int = 2_000_000_000,
        relock_span_ns: int = 1_000_000_000,
        max_drift_ppm: float = 1000.0,
        jump_threshold_ns: int = 5_000_000,
        jump_confirm_ns: int = 500_000_000,
        support_fraction: float = 0.5,
        fit: str = "hull",
        max_points: int = 8192,
    ) -> None:
        if fit not in FITS:
            raise ValueError(f"fit={fit!r} must be one of {FITS}")
        if max_points < self.MLE_MIN_POINTS:
            raise ValueError(f"max_points={max_points} must be >= {self.MLE_MIN_POINTS}")
        if not 0.0 <= support_fraction <= 1.0:
            raise ValueError(f"support_fraction={support_fraction} must be within [0, 1]")
        if window_ns <= 0 or bin_ns <= 0 or window_ns < 4 * bin_ns:
            raise ValueError(
                f"window_ns={window_ns} and bin_ns={bin_ns}: both must be > 0 and the window >= 4 bins"
            )
        if jump_threshold_ns <= 0 or jump_confirm_ns < 0:
            raise ValueError(
                f"jump_threshold_ns={jump_threshold_ns} must be > 0, jump_confirm_ns={jump_confirm_ns} >= 0"
            )
        self.window_ns = float(window_ns)
        self.bin_ns = float(bin_ns)
        self.lock_span_ns = float(lock_span_ns)
        self.relock_span_ns = float(relock_span_ns)
        self.max_drift = max_drift_ppm * 1e-6
        self.jump_threshold_ns = float(jump_threshold_ns)
        self.jump_confirm_ns = int(jump_confirm_ns)
        self.max_bins = math.ceil(window_ns / bin_ns) + 2
        self.support_fraction = float(support_fraction)
        self.fit = fit
        self.max_points = int(max_points)
        self.mle_fits = 0  # envelope fits used
        self.mle_fallbacks = 0  # envelope fits that failed or were implausible (hull line kept)
        self.mle_shape = math.nan  # fitted gamma shape of the newest envelope fit
        self.points = 0
        self.segments = 0
        self.jumps = 0
        self.implausible_fits = 0
        self.steps = 0  # downward offset steps absorbed by shifting the window (see STEP_NS)
        self._drift_known = False
        self._b = 0.0  # drift (dimensionless) of the line
        self._reseed_state()

    # ------------------------------------------------------------------ state
    def _reseed_state(self) -> None:
        self._seeded = False
        self._x0 = 0.0  # device-time origin of the segment (caller units, ns)
        self._y0 = 0  # host-time origin of the segment (int ns)
        self._c = 0.0  # line: r(x) = c + b * x, with r = (y - y0) - (x - x0)
        # per-bin minima of the window (lists: the oldest leaves with a del, the hull indexes them)
        self._bins_x: list[float] = []
        self._bins_r: list[float] = []
        # the lower hull of the bins (indices into them), kept across bins: a new bin extends the chain,
        # a bin leaving the window only redoes the chain up to the next hull vertex (every other vertex
        # stays one: removing points of a hull keeps its remaining vertices). None: rebuild at the refit
        self._hull: list[int] | None = []
        # raw window points (only for fit="envelope_mle")
        self._pts_x: deque[float] = deque()
        self._pts_r: deque[float] = deque()
        self._bin_index = -1
        self._bin_x = 0.0
        self._bin_r = math.inf
        self._first_x = 0.0
        self._last_x = 0.0
        self._late_since: int | None = None
        self._excess_ns = math.inf
        # (b, c) of the newest refit whose median excess (status only) is not computed yet: it is worked
        # out when read, or before the bins change (the same numbers as computing it at every refit)
        self._excess_line: tuple[float, float] | None = None
        self._locked = False

    def reset(self, *, keep_drift: bool = True) -> None:
        """Start a new segment (device reset: the device time base restarted). Keeps the drift if asked."""
        self._reseed_state()
        if not keep_drift:
            self._b = 0.0
            self._drift_known = False

    def _seed(self, x: float, y: int) -> None:
        self._reseed_state()
        self._seeded = True
        self.segments += 1
        self._x0 = x
        self._y0 = y
        self._c = 0.0
        self._first_x = 0.0
        self._last_x = 0.0
        self._bin_index = 0
        self._bin_x = 0.0
        self._bin_r = 0.0

    # ------------------------------------------------------------------ feeding
    def add(self, x_ns: float, y_ns: int) -> float:
        """Feed one observation: device time ``x_ns`` (float ns), host arrival ``y_ns`` (int ns).

        Returns the observation's distance above the line *before* it was used (ns; >= 0 normally,
        negative when it lowered the line). Returns 0.0 for the observation that seeds a segment.
        """
        self.points += 1
        if not self._seeded:
            self._seed(x_ns, y_ns)
            return 0.0
        xs = x_ns - self._x0
        r = float(y_ns - self._y0) - xs
        line = self._c + self._b * xs
        d = r - line
        if d < -self.jump_threshold_ns:
            # arrival earlier than the bound allows by far: the device clock jumped forward / restarted
            self.jumps += 1
            self._seed(x_ns, y_ns)
            return d
        if d > self.jump_threshold_ns:
            if self._late_since is None:
                self._late_since = y_ns
            elif y_ns - self._late_since >= self.jump_confirm_ns:
                # every arrival for jump_confirm_ns is far above the line: the device clock jumped back
                self.jumps += 1
                self._seed(x_ns, y_ns)
                return d
        else:
            self._late_since = None
        if d < 0.0:
            self._c += d  # keep the line a lower bound right away
            if self._locked and d < -self.STEP_NS:
                # an offset step (the latency floor dropped, or the device time skipped ahead): shift the
                # window's minima with the line, or the hull would join old and new floors into a false
                # drift and the line would err by up to the step for a whole window
                self._settle_excess(len(self._bins_r))
                self._bins_r = [r + d for r in self._bins_r]
                self._hull = None  # shifted values: rebuild the hull (exactly as from scratch)
                self._pts_r = deque(r + d for r in self._pts_r)
                if self._bin_r != math.inf:
                    self._bin_r += d
                self.steps += 1
        self._last_x = max(self._last_x, xs)
        if self.fit == "envelope_mle":
            self._pts_x.append(xs)
            self._pts_r.append(r)
        bi = int(xs // self.bin_ns)
        if bi == self._bin_index:
            if r < self._bin_r:
                self._bin_r = r
                self._bin_x = xs
        elif bi > self._bin_index:
            self._close_bin()
            self._bin_index = bi
            self._bin_x = xs
            self._bin_r = r
        # bi < current bin: a reordered observation; it already served as a bound above
        return d

    def _close_bin(self) -> None:
        if self._bin_r == math.inf:
            return
        bx, br = self._bins_x, self._bins_r
        bx.append(self._bin_x)
        br.append(self._bin_r)
        self._bin_r = math.inf
        horizon = self._bin_x - self.window_ns
        cut = 0
        while cut < len(bx) and (bx[cut] < horizon or len(bx) - cut > self.max_bins):
            cut += 1
        if cut and len(bx) - cut <= 1:
            self._settle_excess(len(bx) - 1)  # the refit keeps the old figure (see _refit), from the old bins
        hull = self._hull
        if hull is not None:
            _lower_hull(bx, br, len(bx) - 1, hull=hull)
        if cut:
            del bx[:cut], br[:cut]
            if hull is not None:
                # the surviving vertices stay vertices; only the chain up to the first of them is redone
                k = 0
                while k < len(hull) and hull[k] < cut:
                    k += 1
                if k < len(hull):
                    first = hull[k] - cut
                    self._hull = _lower_hull(bx, br, 0, first + 1) + [h - cut for h in hull[k + 1:]]
                else:
                    self._hull = None
        px, pr = self._pts_x, self._pts_r
        while px and (px[0] < horizon or len(px) > self.max_points):
            px.popleft()
            pr.popleft()
        self._refit()

    def _refit(self) -> None:
        n = len(self._bins_x)
        if n == 0:
            return
        xs = self._bins_x
        rs = self._bins_r
        if n == 1:
            # one minimum: keep the drift, pass the line through it unless it is already lower
            self._c = min(self._c, rs[0] - self._b * xs[0])
            return
        hull = self._hull
        if hull is None:
            hull = self._hull = _lower_hull(xs, rs)
        xm = xs[0] + self.support_fraction * (xs[-1] - xs[0])
        b = self._b
        c = self._c
        if len(hull) >= 2:
            # the hull edge over the mean x: minimises the summed distance of all points above it
            k = 0
            while k < len(hull) - 2 and xs[hull[k + 1]] < xm:
                k += 1
            i, j = hull[k], hull[k + 1]
            dx = xs[j] - xs[i]
            if dx > 0.0:
                b_new = (rs[j] - rs[i]) / dx
                if abs(b_new) <= self.max_drift:
                    b = b_new
                    c = rs[i] - b * xs[i]
                else:
                    self.implausible_fits += 1
        if self.fit == "envelope_mle" and xs[-1] - xs[0] >= self.MLE_MIN_SPAN_NS:
            b, c = self._envelope_fit(b, c)
        # the line must stay below the still-open bin's minimum too
        if self._bin_r != math.inf:
            c = min(c, self._bin_r - b * self._bin_x)
        self._b = b
        self._c = c
        span = xs[-1] - xs[0]
        self._excess_line = (b, c)
        need = self.relock_span_ns if self._drift_known else self.lock_span_ns
        if span >= need and n >= 4:
            if not self._locked:
                self._locked = True
            self._drift_known = True

    def _settle_excess(self, n: int) -> None:
        """Work out the pending median excess of the newest refit over its ``n`` bins (the first ``n``)."""
        if self._excess_line is None:
            return
        b, c = self._excess_line
        self._excess_line = None
        xs, rs = self._bins_x, self._bins_r
        excess = sorted(rs[t] - (c + b * xs[t]) for t in range(n))
        self._excess_ns = excess[n // 2]

    def _envelope_fit(self, b_hull: float, c_hull: float) -> tuple[float, float]:
        """Refine the hull line (b, c) by the gamma-excess likelihood over the raw window points.

        Parameters of the search: offset change (us) at the points' mean x, drift change (ppm), shape
        k; the gamma scale is profiled out (theta = mean excess / k). Returns the hull line when there
        are too few points, the fit fails, or its drift is implausible (counted in ``mle_fallbacks``).
        """
        n = len(self._pts_x)
        if n < self.MLE_MIN_POINTS:
            return b_hull, c_hull
        x = np.fromiter(self._pts_x, dtype=np.float64, count=n)
        base = np.fromiter(self._pts_r, dtype=np.float64, count=n) - (c_hull + b_hull * x)
        xm = float(x.mean())
        xc = (x - xm) * 1e-6  # drift in ppm times this is ns
        k_lo, k_hi = self.MLE_SHAPE_RANGE

        # ~90 evaluations per fit: one scratch array, no allocation per evaluation (same arithmetic, in the
        # same order, as the allocating form: bit-identical fits)
        buf = np.empty(n)

        def neg_loglik(p: np.ndarray) -> float:
            k = min(max(float(p[2]), k_lo), k_hi)
            e = np.multiply(xc, p[1], out=buf)
            e += p[0] * 1e3
            np.subtract(base, e, out=e)  # base - (dc + db x): the excess over the candidate line
            if not e.min() > 0.0:  # (also NaN)
                return 1e300  # the line must stay below every point (finite: keeps the simplex test finite)
            em = float(e.sum()) / n
            ll = (k - 1.0) * float(np.log(e, out=e).sum()) - n * k * math.log(em / k) - n * k - n * float(gammaln(k))
            return -ll

        k0 = self.mle_shape if math.isfinite(self.mle_shape) else 2.0  # warm start: the shape changes slowly
        # start 1 us below the lowest point (points of the open bin may lie below the hull line)
        x0 = np.array([min(-1.0, float(base.min()) * 1e-3 - 1.0), 0.0, k0])
        simplex = np.array([x0, x0 + [-5.0, 0.0, 0.0], x0 + [0.0, 0.5, 0.0], x0 + [0.0, 0.0, 1.0]])
        try:
            res = minimize(
                neg_loglik, x0, method="Nelder-Mead",
                options={"initial_simplex": simplex, "xatol": 1e-2, "fatol": 1e-3, "maxiter": 400},
            )
        except (ValueError, FloatingPointError):
            self.mle_fallbacks += 1
            return b_hull, c_hull
        dc_us, db_ppm, k = (float(v) for v in res.x)
        b = b_hull + db_ppm * 1e-6
        if not (res.fun < 1e299 and math.isfinite(b) and abs(b) <= self.max_drift):
            self.mle_fallbacks += 1
            return b_hull, c_hull
        self.mle_fits += 1
        self.mle_shape = min(max(k, k_lo), k_hi)
        # line: c_hull + b_hull x + dc + db (x - xm)  ->  c + b x
        c = c_hull + dc_us * 1e3 - db_ppm * 1e-6 * xm
        return b, c

    # ------------------------------------------------------------------ reading
    @property
    def locked(self) -> bool:
        """True when the window spans enough device time for a trusted drift (see ``lock_span_ns``)."""
        return self._locked

    @property
    def segment_span_ns(self) -> float:
        """Device time from the current segment's first observation to its newest (0 before any)."""
        return self._last_x if self._seeded else 0.0

    def status(self, latency_ns: int = 0) -> ClockStatus:
        """Snapshot for reporting; ``offset_ns`` is at the newest device time, minus ``latency_ns``."""
        if not self._seeded:
            return ClockStatus(0, 0.0, math.inf, False, self.points, self.segments, self.jumps)
        x = self._x0 + self._last_x
        off = round(self.predict(x) - x) - latency_ns
        self._settle_excess(len(self._bins_x))
        unc = self._excess_ns if self._excess_ns != math.inf else math.inf
        return ClockStatus(int(off), self.drift_ppm, unc, self._locked, self.points, self.segments, self.jumps)


class LeastSquaresLine(_LineReadout):
    """Baseline only (bench/timing_accuracy.py): sliding-window least squares of arrival on device time.

    Same feeding interface as :class:`LowerBoundLine`; keeps the last ``window_points`` observations and
    refits every ``refit_every`` points. It is biased by the mean latency and by late bursts: that is
    the point of comparing against it. Not for production use.
    """

    def __init__(self, *, window_points: int = 14_400, refit_every: int = 72) -> None:
        self.window_points = window_points
        self.refit_every = refit_every
        self._xs: deque[float] = deque(maxlen=window_points)
        self._rs: deque[float] = deque(maxlen=window_points)
        self._seeded = False
        self._x0 = 0.0
        self._y0 = 0
        self._c = 0.0
        self._b = 0.0
        self._n = 0
        self.points = 0
        self.jumps = 0  # never detects jumps: interface parity with LowerBoundLine
        self.segments = 1

    def add(self, x_ns: float, y_ns: int) -> float:
        """Feed one observation; returns its residual against the line before the update."""
        self.points += 1
        if not self._seeded:
            self._seeded = True
            self._x0 = x_ns
            self._y0 = y_ns
        xs = x_ns - self._x0
        r = float(y_ns - self._y0) - xs
        d = r - (self._c + self._b * xs)
        self._xs.append(xs)
        self._rs.append(r)
        self._n += 1
        if self._n % self.refit_every == 0 or self._n < 16:
            self._refit()
        return d

    def _refit(self) -> None:
        import numpy as np

        x = np.fromiter(self._xs, dtype=np.float64)
        r = np.fromiter(self._rs, dtype=np.float64)
        if len(x) < 2 or x[-1] - x[0] < 1.0:
            self._c = float(r.mean())
            return
        xm = x.mean()
        rm = r.mean()
        dx = x - xm
        self._b = float((dx * (r - rm)).sum() / (dx * dx).sum())
        self._c = float(rm - self._b * xm)

    @property
    def locked(self) -> bool:
        """True after 16 observations (the baseline has no lock criterion of its own)."""
        return self._n >= 16

    @property
    def segment_span_ns(self) -> float:
        """Device time from the first observation since the last reset to the newest (0 before any)."""
        return self._xs[-1] if self._xs else 0.0

    def status(self, latency_ns: int = 0) -> ClockStatus:
        return ClockStatus(round(self._y0 + self._c - self._x0) - latency_ns, self.drift_ppm, math.nan, self.locked, self.points, self.segments, 0)

    def reset(self, *, keep_drift: bool = True) -> None:
        """Start over (a device reset); the drift is kept when asked."""
        b = self._b
        self._xs.clear()
        self._rs.clear()
        self._seeded = False
        self._c = 0.0
        self._n = 0
        self._b = b if keep_drift else 0.0
        self.segments += 1

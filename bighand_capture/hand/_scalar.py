"""The per-frame IK for the live service: one numba kernel plus the angles in Python floats (``math``).

Why a second implementation: numpy costs about a microsecond per call whatever the array size, and the
vectorised IK makes ~400 calls, so one frame through it takes ~0.3-1 ms. It mirrors ``HandIK._solve``
step by step (same flags, same thresholds); tests/hand/test_hand_ik.py checks both agree on random poses
and on every degenerate case.

Bit-identical to the previous per-frame code: replay re-annotates recordings made by it and must
reproduce them bit for bit. That code was built from small vector helpers (_qmat, _mv, _cross, _dot,
_unit; ~170 us per frame, mostly call and tuple overhead). ``_kernel_source`` is the same algorithm as one
flat function on local floats with the helpers' operand order kept in every expression (no
reassociation), compiled by numba (fastmath off, no FMA contraction: IEEE +, -, *, /, sqrt give the same
bits as CPython), ~3 us; run as plain Python (its ``.py_func``, or everything under NUMBA_DISABLE_JIT=1)
it is the readable, debuggable version of the same code. Only ``math.hypot`` and ``math.atan2`` of the
five finger angles and the wrist rotation stay in Python (``ScalarIK.solve``): CPython's hypot is its own
algorithm, not libm's, and CPython's atan2 handles NaN/inf itself. About 25 us per frame in all.
tests/hand/test_hand_ik_live_bits.py compares every float's bit pattern and every flag with a frozen copy
of the helper version (tests/hand/hand_scalar_reference.py), and the compiled kernel with its own source
run as Python.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from bighand_capture.hand.ik import IKOptions
    from bighand_capture.hand.kinematics import ShapeFrames

# flag bits (duplicated as ints to avoid enum overhead per frame; asserted equal in ik.py)
SENSOR_MISSING = 0x1
SENSOR_INVALID = 0x2
COLLINEAR = 0x4
BEYOND_REACH = 0x8
TOO_CLOSE = 0x10
SIDE_CONFLICT = 0x20
GIMBAL = 0x80
NOT_COMPUTED = 0x100
AMBIGUOUS = 0x200
_TANGENT_MM = 1e-10
#: added to the widened limits: a truth exactly at the widened limit (a grid point) is not lost to rounding
LIMIT_EPS_DEG = 1e-6
#: gains of the continuity's alpha-beta filter on each finger's signed PIP flexion (per frame): the side is
#: that of the flexion it predicts; a small rate gain keeps noise near 0 deg from flipping the side
#: (bench/ik_ambiguity.py: 0.5 and 0.05 are right on 54% of hyperextended frames under 0.31 mm jitter, the
#: previous two frames' extrapolation on 42%, frame by frame 26%)
CONT_ALPHA = 0.5
CONT_BETA = 0.05
_NAN = float("nan")
_DEG = 180.0 / math.pi
_MISSING_NC = SENSOR_MISSING | NOT_COMPUTED
_INVALID_NC = SENSOR_INVALID | NOT_COMPUTED


def prior_constants(flexion_limits_deg: np.ndarray, margin_deg: float, b1_mm: np.ndarray) -> np.ndarray:
    """(5, 8) per finger for the PIP choice: the MCP-flexion limits as bounds on the proximal bone's palmar
    component times its length (b1 sin(limit): no asin per frame; +-inf where a limit is beyond +-90 deg),
    within (lo, hi) and widened by ``margin_deg`` (lo, hi), then the PIP and DIP limits (lo, hi) in deg."""
    lim = np.asarray(flexion_limits_deg, dtype=np.float64)
    out = np.empty((5, 8))
    for k, m in enumerate((0.0, margin_deg)):
        lo, hi = lim[:, 0] - m, lim[:, 1] + m
        out[:, 2 * k] = np.where(lo > -90.0, b1_mm * np.sin(np.deg2rad(np.maximum(lo, -90.0))), -np.inf)
        out[:, 2 * k + 1] = np.where(hi < 90.0, b1_mm * np.sin(np.deg2rad(np.minimum(hi, 90.0))), np.inf)
    out[:, 4:] = lim[:, 2:]
    return out


class ScalarIK:
    """Constants of one shape as Python floats (precomputed once), and the per-frame solve."""

    def __init__(self, sf: ShapeFrames, options: IKOptions, prior: np.ndarray) -> None:
        self.mirror = float(sf.mirror)
        self.wrist = tuple(float(x) for x in sf.wrist_s6)
        self.hand_cols = tuple(tuple(float(sf.hand_in_s6[m, k]) for m in range(3)) for k in range(3))
        self.qh = tuple(float(x) for x in sf.hand_quat_s6)
        self.tdm = options.pip_plane == "tdm"
        self.collinear_tol = float(options.collinear_tol_mm)
        self.reach_tol = float(options.reach_tol_mm)
        self.qtol = float(options.quat_norm_tol)
        self.prior = options.pip_choice == "prior"
        self.margin = float(options.prior_margin_deg) + LIMIT_EPS_DEG
        self.amb_tol = float(options.ambiguity_tol_mm)

        def vec(a: np.ndarray) -> tuple[float, float, float]:
            return (float(a[0]), float(a[1]), float(a[2]))

        # per finger: MCP in S6, V1, V2, V3 in the nail sensor, bones MCP-PIP and PIP-DIP, r, l1, l2, and the
        # rest axes k in hand coordinates (rest[k][m] = rest_in_hand[f, m, k])
        self.fingers = tuple(
            (vec(sf.mcp_s6[f]), vec(sf.v1[f]), vec(sf.v2[f]), vec(sf.v3[f]),
             float(sf.bones[f, 0]), float(sf.bones[f, 1]), float(sf.r[f]), float(sf.l1[f]), float(sf.l2[f]),
             tuple(tuple(float(sf.rest_in_hand[f, m, k]) for m in range(3)) for k in range(3)))
            for f in range(5)
        )  # fmt: skip
        # the same constants as arrays for the kernel, then the prior's limits (prior_constants)
        self._fc = np.array([[*fc[0], *fc[1], *fc[2], *fc[3], *fc[4:9], *(c for row in fc[9] for c in row),
                              *np.asarray(prior, dtype=np.float64)[f]]
                             for f, fc in enumerate(self.fingers)], dtype=np.float64)  # fmt: skip
        assert self._fc.shape == (5, 34)
        self._pc = np.array([*self.wrist, *(c for col in self.hand_cols for c in col)], dtype=np.float64)
        self._nan63 = np.full(63, _NAN)
        self._nan31 = np.full(31, _NAN)
        self._nan5 = np.full(5, _NAN)
        self._no_cs = np.full((5, 2), _NAN)  # continuity buffer when none is used (the kernel leaves it alone)
        self._all_given = np.ones(6, dtype=np.bool_)
        # warm-up: compile (or load from numba's cache) now, not on the first live frame
        self._kernel = _compiled_kernel()
        self.solve(np.zeros((6, 3)), np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (6, 1)), None)

    def kernel_options(self) -> tuple[bool, float, float, float, bool, float, float]:
        """The option arguments of the kernel, in its order (tdm .. atol)."""
        return (self.tdm, self.collinear_tol, self.reach_tol, self.qtol, self.prior, self.margin, self.amb_tol)

    def solve(
        self, pos: np.ndarray, quat: np.ndarray, valid: np.ndarray | None, continuity: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One frame -> (joints (21,3), dof (31,), joint_flags (21,), dof_flags (31,), reach_excess (5,),
        pip_ambiguity_mm (5,)). ``continuity``: a (5, 2) float64 PipContinuity buffer, updated in place.

        The numba kernel does all but the last step; ``math.hypot`` and ``math.atan2`` of the finger and wrist
        angles stay in Python (CPython's hypot is its own algorithm, not libm's, and atan2's special cases
        are CPython's), so the results are bit-identical to the helper-based version this replaced
        (tests/hand/hand_scalar_reference.py).
        """
        J = self._nan63.copy()
        dof = self._nan31.copy()
        ex = self._nan5.copy()
        amb = self._nan5.copy()
        jf = np.zeros(21, dtype=np.uint32)
        df = np.zeros(31, dtype=np.uint32)
        a = np.empty((5, 10))
        qs = np.empty((6, 4))
        given = self._all_given if valid is None else np.ascontiguousarray(valid, dtype=np.bool_)
        cs = self._no_cs if continuity is None else continuity
        palm_ok = self._kernel(np.ascontiguousarray(pos, dtype=np.float64), np.ascontiguousarray(quat, dtype=np.float64),
                          given, self._fc, self._pc, self.tdm, self.collinear_tol, self.reach_tol, self.qtol,
                          self.prior, self.margin, self.amb_tol, cs, continuity is not None,
                          J, jf, dof, df, ex, a, qs, amb)  # fmt: skip
        ang = [_NAN] * 25
        atan2 = math.atan2
        mirror = self.mirror
        rows = a.tolist()
        for f in range(5):
            base = 6 + 5 * f
            if df[base] & NOT_COMPUTED:
                continue
            yb0, yb1, yb2, xr0, xr1, xr2, pn, pd, dn, dd = rows[f]
            horiz = math.hypot(yb0, yb1)
            abd = atan2(yb0, yb1)
            flex = atan2(yb2, horiz)
            if horiz < 1e-9:  # gimbal
                ca, sa = 1.0, 0.0
                df[base] |= GIMBAL
                df[base + 2] |= GIMBAL
            else:
                ca, sa = yb1 / horiz, yb0 / horiz
            twist = atan2(yb2 * (sa * xr0 + ca * xr1) - horiz * xr2, ca * xr0 - sa * xr1)
            k = 5 * f
            ang[k] = twist * mirror * _DEG
            ang[k + 1] = flex * _DEG
            ang[k + 2] = abd * mirror * _DEG
            ang[k + 3] = atan2(pn, pd) * _DEG
            ang[k + 4] = atan2(dn, dd) * _DEG
        dof[6:] = ang
        if palm_ok:
            dof[3:6] = _rotvec_deg(_qmul(tuple(qs[5].tolist()), self.qh))
        return J.reshape(21, 3), dof, jf, df, ex, amb


@functools.cache
def _compiled_kernel():  # type: ignore[no-untyped-def]
    """``_kernel_source`` compiled by numba (imported here, not at module import: it takes ~0.4 s).

    cache=True keeps the machine code in __pycache__ across processes; fastmath off and the operand order
    kept in ``_kernel_source`` give IEEE results identical to CPython's float arithmetic (checked bit for
    bit against the source run as Python, ``.py_func``, by tests/hand/test_hand_ik_live_bits.py).
    error_model="python": a division by zero would raise ZeroDivisionError rather than give inf or NaN
    (none is reachable: every divisor is guarded).
    """
    from bighand_capture.jit import njit_cached

    return njit_cached(nogil=True, fastmath=False, error_model="python")(_kernel_source)


def _kernel_source(P, Q, given, FC, PC, tdm, ctol, rtol, qtol, prior, margin, atol, CS, use_cs,  # pragma: no cover (compiled)
                   J, jf, dof, df, EX, A, QS, AMB):
    """The flat per-frame solve (compiled by ``_compiled_kernel``; as plain Python when numba's JIT is off).

    Inputs: P (6, 3), Q (6, 4), given (6,) bool, per-finger constants FC (5, 34) (the last 8:
    prior_constants), palm constants PC (12,), options, the continuity state CS (5, 2) (read and updated
    when use_cs). Outputs (filled here; J, dof, EX, AMB pre-filled with NaN, jf, df with 0): flat joints
    J (63,), joint flags jf (21,), dof (31,) (wrist position only), dof flags df (31,) (without GIMBAL),
    reach excess EX (5,), per finger A (5, 10) the inputs of the five angles (yb0..2, xr0..2, PIP and DIP
    atan2 arguments), normalised quaternions QS (6, 4), PIP ambiguity AMB (5,) mm. Returns whether the
    palm sensor is usable. The choice between the two PIP solutions mirrors ik._candidates_in_limits.
    """
    # every name below is bound on all paths (numba types them once); the values are reassigned before use
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = t0 = t1 = t2 = 0.0
    hx0 = hx1 = hx2 = hy0 = hy1 = hy2 = hz0 = hz1 = hz2 = m0 = m1 = m2 = 0.0
    usable = np.zeros(6, dtype=np.bool_)
    sflag = np.zeros(6, dtype=np.int64)
    for s in range(6):
        w, x, y, z = Q[s, 0], Q[s, 1], Q[s, 2], Q[s, 3]
        qn = math.sqrt(w * w + x * x + y * y + z * z)
        if not given[s]:
            sflag[s] = _MISSING_NC
            continue
        p0, p1, p2 = P[s, 0], P[s, 1], P[s, 2]
        if math.isfinite(qn) and math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2) and abs(qn - 1.0) <= qtol:
            usable[s] = True
            QS[s, 0], QS[s, 1], QS[s, 2], QS[s, 3] = w / qn, x / qn, y / qn, z / qn
        else:
            sflag[s] = _INVALID_NC
    palm_ok = usable[5]
    s5 = sflag[5]
    for k in range(6):
        jf[k] = s5
    if palm_ok:
        # _qmat(*qs[5])
        w, x, y, z = QS[5, 0], QS[5, 1], QS[5, 2], QS[5, 3]
        xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
        a0, a1, a2 = 1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)
        a3, a4, a5 = 2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)
        a6, a7, a8 = 2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)
        t0, t1, t2 = P[5, 0], P[5, 1], P[5, 2]
        c0, c1, c2 = PC[0], PC[1], PC[2]
        J[0] = (a0 * c0 + a1 * c1 + a2 * c2) + t0
        J[1] = (a3 * c0 + a4 * c1 + a5 * c2) + t1
        J[2] = (a6 * c0 + a7 * c1 + a8 * c2) + t2
        # hand axes (columns of S6 rotation @ hand_in_s6)
        c0, c1, c2, d0, d1, d2, e0, e1, e2 = PC[3], PC[4], PC[5], PC[6], PC[7], PC[8], PC[9], PC[10], PC[11]
        hx0, hx1, hx2 = a0 * c0 + a1 * c1 + a2 * c2, a3 * c0 + a4 * c1 + a5 * c2, a6 * c0 + a7 * c1 + a8 * c2
        hy0, hy1, hy2 = a0 * d0 + a1 * d1 + a2 * d2, a3 * d0 + a4 * d1 + a5 * d2, a6 * d0 + a7 * d1 + a8 * d2
        hz0, hz1, hz2 = a0 * e0 + a1 * e1 + a2 * e2, a3 * e0 + a4 * e1 + a5 * e2, a6 * e0 + a7 * e1 + a8 * e2
    for f in range(5):
        cs1 = cs2 = _NAN
        if use_cs:  # this finger's tracked flexion and rate; forgotten unless its PIP is computed below
            cs1, cs2 = CS[f, 0], CS[f, 1]
            CS[f, 0] = CS[f, 1] = _NAN
        b1, b2, r, l1, l2 = FC[f, 12], FC[f, 13], FC[f, 14], FC[f, 15], FC[f, 16]
        ip = 6 + 3 * f  # PIP joint index (DIP ip + 1, TIP ip + 2)
        jp = 3 * ip  # its x in the flat joint list
        sf_ = sflag[f]
        jf[ip + 1] = jf[ip + 2] = sf_
        jf[ip] = sf_ | s5
        if palm_ok:
            c0, c1, c2 = FC[f, 0], FC[f, 1], FC[f, 2]
            m0 = (a0 * c0 + a1 * c1 + a2 * c2) + t0
            m1 = (a3 * c0 + a4 * c1 + a5 * c2) + t1
            m2 = (a6 * c0 + a7 * c1 + a8 * c2) + t2
            k = 3 + 3 * f
            J[k], J[k + 1], J[k + 2] = m0, m1, m2
        if not usable[f]:
            base = 6 + 5 * f
            df[base] = df[base + 1] = df[base + 2] = df[base + 3] = df[base + 4] = jf[ip] | jf[ip + 1] | s5
            continue
        # nail sensor rotation _qmat(*qs[f])
        w, x, y, z = QS[f, 0], QS[f, 1], QS[f, 2], QS[f, 3]
        xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
        f0, f1, f2 = 1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)
        f3, f4, f5 = 2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)
        f6, f7, f8 = 2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)
        c0, c1, c2 = FC[f, 3], FC[f, 4], FC[f, 5]
        v10, v11, v12 = f0 * c0 + f1 * c1 + f2 * c2, f3 * c0 + f4 * c1 + f5 * c2, f6 * c0 + f7 * c1 + f8 * c2
        c0, c1, c2 = FC[f, 6], FC[f, 7], FC[f, 8]
        v20, v21, v22 = f0 * c0 + f1 * c1 + f2 * c2, f3 * c0 + f4 * c1 + f5 * c2, f6 * c0 + f7 * c1 + f8 * c2
        lo0, lo1, lo2 = P[f, 0], P[f, 1], P[f, 2]
        o0, o1, o2 = lo0 + r * v20, lo1 + r * v21, lo2 + r * v22
        tp0, tp1, tp2 = o0 + l1 * v10, o1 + l1 * v11, o2 + l1 * v12
        dp0, dp1, dp2 = o0 - l2 * v10, o1 - l2 * v11, o2 - l2 * v12
        J[jp + 3], J[jp + 4], J[jp + 5] = dp0, dp1, dp2
        J[jp + 6], J[jp + 7], J[jp + 8] = tp0, tp1, tp2
        base = 6 + 5 * f
        if not palm_ok:
            df[base] = df[base + 1] = df[base + 2] = df[base + 3] = df[base + 4] = jf[ip] | sf_ | s5
            continue
        c0, c1, c2 = FC[f, 9], FC[f, 10], FC[f, 11]
        xs0, xs1, xs2 = f0 * c0 + f1 * c1 + f2 * c2, f3 * c0 + f4 * c1 + f5 * c2, f6 * c0 + f7 * c1 + f8 * c2

        # -- PIP (was _pip) --
        md0, md1, md2 = dp0 - m0, dp1 - m1, dp2 - m2
        mt0, mt1, mt2 = tp0 - m0, tp1 - m1, tp2 - m2
        cc0, cc1, cc2 = md1 * mt2 - md2 * mt1, md2 * mt0 - md0 * mt2, md0 * mt1 - md1 * mt0
        d_md = math.sqrt(md0 * md0 + md1 * md1 + md2 * md2)
        t_off = math.sqrt(cc0 * cc0 + cc1 * cc1 + cc2 * cc2) / (d_md if d_md > 1e-9 else 1.0)
        collinear = t_off < ctol
        geo = 0
        conflict = False
        if tdm:
            n = math.sqrt(cc0 * cc0 + cc1 * cc1 + cc2 * cc2)
            if not n > 1e-12:  # also NaN
                n = 1.0
            xt0, xt1, xt2 = cc0 / n, cc1 / n, cc2 / n
            if collinear:
                ax0, ax1, ax2 = xs0, xs1, xs2
                geo = COLLINEAR
            else:
                ax0, ax1, ax2 = xt0, xt1, xt2
                if xt0 * xs0 + xt1 * xs1 + xt2 * xs2 < 0.0:
                    geo = SIDE_CONFLICT
                    conflict = True
                    if prior:  # the normal oriented as the flexion axis: +w is the flexed side
                        ax0, ax1, ax2 = -xt0, -xt1, -xt2
        else:
            ax0, ax1, ax2 = xs0, xs1, xs2
        h_m = (m0 - dp0) * ax0 + (m1 - dp1) * ax1 + (m2 - dp2) * ax2
        mi0, mi1, mi2 = m0 - h_m * ax0, m1 - h_m * ax1, m2 - h_m * ax2
        b1p_sq = b1 * b1 - h_m * h_m
        b1p = math.sqrt(b1p_sq) if b1p_sq > 0.0 else 0.0
        e0, e1, e2 = dp0 - mi0, dp1 - mi1, dp2 - mi2
        d = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        dd = d if d > 1e-9 else 1.0
        u0, u1, u2 = e0 / dd, e1 / dd, e2 / dd
        excess = d - (b1p + b2)
        too_close = d < abs(b1p - b2) or d <= 1e-9 or b1p_sq <= 0.0
        if excess > _TANGENT_MM:  # beyond reach
            geo |= BEYOND_REACH
            s_ = b1p + b2
            aa = d * b1p / (1e-9 if 1e-9 > s_ else s_)  # noqa: FURB136  max(b1p + b2, 1e-9) of the old code, NaN kept
            hh = 0.0
        else:
            aa = (b1p * b1p - b2 * b2 + d * d) / (2.0 * dd)
            if abs(excess) <= _TANGENT_MM:  # tangent
                hh = 0.0
            else:
                h_sq = (b1p + b2 - d) * (d + b2 - b1p) * (d + b1p - b2) * (d + b1p + b2) / (4.0 * dd * dd)
                hh = math.sqrt(h_sq) if h_sq > 0.0 else 0.0  # max(0.0, h_sq)
        w0, w1, w2 = u1 * ax2 - u2 * ax1, u2 * ax0 - u0 * ax2, u0 * ax1 - u1 * ax0

        # -- the two solutions mi + aa u +- hh w (ik._candidates_in_limits): anatomy, continuity, the rule --
        r6, r7, r8 = FC[f, 23], FC[f, 24], FC[f, 25]
        bu0 = hx0 * r6 + hy0 * r7 + hz0 * r8
        bu1 = hx1 * r6 + hy1 * r7 + hz1 * r8
        bu2 = hx2 * r6 + hy2 * r7 + hz2 * r8
        sw = -1.0 if conflict and not prior else 1.0  # side_rule keeps the T-D-M orientation: +w extended
        alpha = math.atan2(hh, aa)
        beta = math.atan2(hh, d - aa)
        pip_deg = (alpha + beta) * _DEG
        psi = math.atan2(-(sw * (v10 * w0 + v11 * w1 + v12 * w2)), v10 * u0 + v11 * u1 + v12 * u2)
        g0 = psi - beta
        if g0 > math.pi:
            g0 -= 2.0 * math.pi
        elif g0 <= -math.pi:
            g0 += 2.0 * math.pi
        dip_f = g0 * _DEG
        g0 = psi + beta
        if g0 > math.pi:
            g0 -= 2.0 * math.pi
        elif g0 <= -math.pi:
            g0 += 2.0 * math.pi
        dip_e = g0 * _DEG
        bq = aa * (bu0 * u0 + bu1 * u1 + bu2 * u2) - h_m * (bu0 * ax0 + bu1 * ax1 + bu2 * ax2)
        side = hh * (sw * (bu0 * w0 + bu1 * w1 + bu2 * w2))
        yf = bq + side  # the proximal bone's palmar component times b1: MCP flexion via prior_constants
        ye = bq - side
        tl, th, tlw, thw = FC[f, 26], FC[f, 27], FC[f, 28], FC[f, 29]
        lp0, lp1, ld0, ld1 = FC[f, 30], FC[f, 31], FC[f, 32], FC[f, 33]
        # the largest excess over a PIP/DIP limit, as ik._candidates_in_limits computes it (all finite here)
        e_f = max(lp0 - pip_deg, pip_deg - lp1, ld0 - dip_f, dip_f - ld1)
        e_e = max(lp0 + pip_deg, -pip_deg - lp1, ld0 - dip_e, dip_e - ld1)
        flex_in = e_f <= 0.0 and tl <= yf <= th
        flex_ok = e_f <= margin and tlw <= yf <= thw
        ext_in = e_e <= 0.0 and tl <= ye <= th
        ext_ok = e_e <= margin and tlw <= ye <= thw
        ext = conflict  # the plane's rule: paper rule (4) in the T-D-M plane, the flexed side in the sensor's
        pred = _NAN
        if cs1 == cs1:  # continuity: the tracked flexion one frame on (alpha-beta filter, see below)
            pred = cs1 + cs2
        if prior:
            if flex_ok != ext_ok:  # one is anatomically impossible
                ext = ext_ok
            elif pred < 0.0 or pred > 0.0:
                ext = pred < 0.0
            elif flex_in != ext_in:  # one within the limits, the other only within the widened ones
                ext = ext_in
        amb = 2.0 * hh if ((flex_ok if ext else ext_ok) or not (ext_ok if ext else flex_ok)) else 0.0
        if too_close:
            geo |= TOO_CLOSE | NOT_COMPUTED
        elif excess > rtol:
            geo |= NOT_COMPUTED
        if not geo & NOT_COMPUTED:
            AMB[f] = amb
            if amb > atol:
                geo |= AMBIGUOUS
            if use_cs:
                z = -pip_deg if ext else pip_deg
                if pred == pred:  # alpha-beta update of the tracked flexion and its rate (deg, deg/frame)
                    res_ = z - pred
                    CS[f, 0] = pred + CONT_ALPHA * res_
                    CS[f, 1] = cs2 + CONT_BETA * res_
                else:
                    CS[f, 0] = z
                    CS[f, 1] = 0.0
        jpip = jf[ip] | geo
        jf[ip] = jpip
        EX[f] = excess if excess > 0.0 else 0.0  # noqa: FURB136  = max(0.0, excess) incl. NaN -> 0.0
        chain = s5 | jpip | sf_
        df[base] = df[base + 1] = df[base + 2] = df[base + 3] = df[base + 4] = chain
        if chain & NOT_COMPUTED:
            continue
        hs_ = -hh if prior and ext else hh
        pp0 = mi0 + aa * u0 + hs_ * w0
        pp1 = mi1 + aa * u1 + hs_ * w1
        pp2 = mi2 + aa * u2 + hs_ * w2
        J[jp], J[jp + 1], J[jp + 2] = pp0, pp1, pp2

        # -- finger angles (was _angles) --
        r0, r1, r2, r3, r4, r5 = FC[f, 17], FC[f, 18], FC[f, 19], FC[f, 20], FC[f, 21], FC[f, 22]
        bs0 = hx0 * r0 + hy0 * r1 + hz0 * r2
        bs1 = hx1 * r0 + hy1 * r1 + hz1 * r2
        bs2 = hx2 * r0 + hy2 * r1 + hz2 * r2
        bt0 = hx0 * r3 + hy0 * r4 + hz0 * r5
        bt1 = hx1 * r3 + hy1 * r4 + hz1 * r5
        bt2 = hx2 * r3 + hy2 * r4 + hz2 * r5
        g0, g1, g2 = pp0 - m0, pp1 - m1, pp2 - m2
        n = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if not n > 1e-12:
            n = 1.0
        yp0, yp1, yp2 = g0 / n, g1 / n, g2 / n
        g0, g1, g2 = dp0 - pp0, dp1 - pp1, dp2 - pp2
        n = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if not n > 1e-12:
            n = 1.0
        ym0, ym1, ym2 = g0 / n, g1 / n, g2 / n
        g0, g1, g2 = tp0 - dp0, tp1 - dp1, tp2 - dp2
        n = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if not n > 1e-12:
            n = 1.0
        yd0, yd1, yd2 = g0 / n, g1 / n, g2 / n
        al = ax0 * yp0 + ax1 * yp1 + ax2 * yp2
        g0, g1, g2 = ax0 - al * yp0, ax1 - al * yp1, ax2 - al * yp2
        n = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if not n > 1e-12:
            n = 1.0
        xp0, xp1, xp2 = g0 / n, g1 / n, g2 / n
        yb0 = bs0 * yp0 + bs1 * yp1 + bs2 * yp2
        yb1 = bt0 * yp0 + bt1 * yp1 + bt2 * yp2
        yb2 = bu0 * yp0 + bu1 * yp1 + bu2 * yp2
        xr0 = bs0 * xp0 + bs1 * xp1 + bs2 * xp2
        xr1 = bt0 * xp0 + bt1 * xp1 + bt2 * xp2
        xr2 = bu0 * xp0 + bu1 * xp1 + bu2 * xp2
        g0, g1, g2 = yp1 * ym2 - yp2 * ym1, yp2 * ym0 - yp0 * ym2, yp0 * ym1 - yp1 * ym0
        A[f, 6] = g0 * xp0 + g1 * xp1 + g2 * xp2
        A[f, 7] = yp0 * ym0 + yp1 * ym1 + yp2 * ym2
        g0, g1, g2 = ym1 * yd2 - ym2 * yd1, ym2 * yd0 - ym0 * yd2, ym0 * yd1 - ym1 * yd0
        A[f, 8] = g0 * xp0 + g1 * xp1 + g2 * xp2
        A[f, 9] = ym0 * yd0 + ym1 * yd1 + ym2 * yd2
        A[f, 0], A[f, 1], A[f, 2] = yb0, yb1, yb2
        A[f, 3], A[f, 4], A[f, 5] = xr0, xr1, xr2
    for k in range(6):
        df[k] = s5
    if palm_ok:
        dof[0], dof[1], dof[2] = J[0], J[1], J[2]
    return palm_ok


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip


def _rotvec_deg(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    vn = math.sqrt(x * x + y * y + z * z)
    if vn > 1e-12:
        f = 2.0 * math.atan2(vn, w) / vn * _DEG
    else:
        f = (2.0 + vn * vn / 3.0) * _DEG
    return (x * f, y * f, z * f)

"""Model-free predictive control: the CFDL model as predictor, QP rolling optimisation.

The command is u(k) = u_c(k) + v*(k): u_c is the feedback correction's command (the
subclass: the PD law of eq 18 or the L1 law of eq 25) and v* the rolling
optimisation's input, eq (16), re-solved every sample period.

Prediction model (eqs 13-14). With the MFAC data model of mfac.py (output y = position
increment per step Tp, dy = Phi du, Phi estimated online on a grid of Tp), an input
held at u(k+m) over step m moves the vehicle to

    p(k+i) = p(k) + i y(k) + Phi sum_{m<i} (u(k+m) - u(k-1)),    i = 1..N,

with y(k) = Tp v(k) the current increment (measured ground velocity). We write it in
the reference's path frame, which turns with the reference, and with the course
relative to the reference's: a vehicle flying the reference keeps constant increments
there, so the linear model is not asked to bend a straight line into the circle (its
second-order error, s^3 / 6R^2 along track, would otherwise bias the speed). The mean
input over step m is u_c(k) + (m + 1/2) f + (v_m + v_{m+1}) / 2: f is the change per
step that u_c makes beyond the reference's own (the L1 law's V kappa minus the
reference's turn rate), and the optimiser's input is a piecewise-linear deviation
with knots v_0 (now) .. v_{N-1}, so that re-solving every sample applies the plan as
it was modelled. The optimiser's input thus enters as x+ = x + Phi v (eq 14: A = I,
B = Phi); Phi is rotated from the measured-course frame to the path frame.

Which input today's increment belongs to. y(k) is measured now, so it is the increment
of the airspeed the inner loop has reached, V_m(k), not of the last command u(k-1),
which the loop reaches about 0.7 s later. Counting the airspeed input from u(k-1) tells
the optimiser that the increment still to come has already arrived: it keeps asking,
and any along-track weight large enough to remove the start's speed deficit quickly
makes the loop oscillate. With `predict_from_airspeed` the airspeed column counts from
the measured airspeed instead, Phi (u - [V_m(k), chi(k-1)]): a measurement, no model
(over MAVLink VFR_HUD's, which the companion then asks for at the control rate). The
course column stays paired with the last command: on a steady turn the course lags a
ramping command by a constant (rate x lag) that never arrives, so pairing it with the
measured course would predict a turn that does not happen (it flew worse: circle
after 20 s 0.0123 m against 0.0077 m); telling the two apart needs the lag, a model.

Rolling optimisation (eq 15) over V = [v_0 .. v_{N-1}]:

    J = sum_i e_i^T W e_i + sum_m v_m^T R v_m + sum_{m>=1} (v_m - v_{m-1})^T S (..),

e_i = p(k+i) - p_ref(k+i) in the path frame, W = diag(q_along, q_cross), R, S diagonal
(airspeed, course). Constraints: airspeed_min <= V_c + v_V <= airspeed_max,
|v_chi| <= course_deviation_max, |chi(k+m) - chi(k+m-1)| <= course_rate_max Tp and
|V(k+m) - V(k+m-1)| <= airspeed_rate_max Tp.

The correction keeps acting over the horizon, so the prediction runs it in the loop:
its law is linear in the predicted errors (the PD of eq 18, or the L1 rate of eq 23
integrated per step), du_c = Kx x + k, and the stage errors become
x = A (c + (L (x) M) k + G V) with A = (I - (L (x) M) Kx)^-1, G = T (x) M (T the map
from knots to summed step means, L the lower triangle of ones). Without this the
optimiser would hold against the correction's integrated course what the correction
is about to unwind. The Hessian 2 (G^T A^T W A G + I (x) R + D^T D (x) S) changes
values with Phi, never its sparsity (a dense upper triangle); the constraint matrix
is constant. OSQP is set up once; each solve updates q, l and u, and Px when Phi has
been re-estimated (once per prediction step), warm-started, unpolished, with a fixed
adaptive-rho interval so results are reproducible.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np
import scipy.sparse as sp

from companion.controllers.base import SampledController, measured_airspeed
from companion.controllers.gains import Gains, LimitGains, MfpcGains
from companion.controllers.mfac import CfdlData
from companion.controllers.qp import OSQP_INFTY, FastQp, upper_pattern
from companion.trajectories import ReferencePoint
from mavlink_bridge.core.vocabulary import VehicleState

Mat2 = tuple[tuple[float, float], tuple[float, float]]


def _kron2(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """np.kron(a, m) for a 2x2 m by one broadcast product: np.kron's generic path costs
    ~28 us on these sizes, a quarter of a re-estimation step."""
    n = a.shape[0]
    return (a[:, None, :, None] * m[None, :, None, :]).reshape(2 * n, 2 * n)


def _inverse(a: np.ndarray) -> np.ndarray:
    """np.linalg.inv(a) for a float matrix known to be invertible (here unit lower
    triangular): the LAPACK call itself, without the wrapper's type and shape checks
    and its error-state context, which after a 10 ms gap cost more than the inverse."""
    if _gufunc_inv is None:  # pragma: no cover - another numpy layout
        return np.linalg.inv(a)
    return _gufunc_inv(a, signature="d->d")


try:
    from numpy.linalg import _umath_linalg

    _gufunc_inv = _umath_linalg.inv
except (ImportError, AttributeError):  # pragma: no cover
    _gufunc_inv = None


class RollingOptimiser:
    """The QP of eqs (15)-(16) for the 2-input, 2-output CFDL prediction model.

    Stage errors x = [x_1 .. x_N] (path frame, vehicle minus reference, 2 each) follow
    x = c + G v + Lm du_c with G = T (x) M, Lm = L (x) M, and the correction's own
    input changes du_c = Kx x + k (its feedback law, linear in the predicted errors;
    Kx = 0 for an open-loop prediction). So x = A (c + Lm k + G v), A = (I - Lm Kx)^-1.
    """

    def __init__(self, g: MfpcGains, limits: LimitGains) -> None:
        self.N = N = g.horizon
        self.n = n = 2 * N
        self.tp = g.prediction_step_s
        self.limits = limits
        self.course_dev_max = g.course_deviation_max_rad
        # v_m are knots of a piecewise-linear deviation (v_0 applies now): step m sees
        # their mean, (v_m + v_{m+1}) / 2, and the last knot is held
        avg = 0.5 * (np.eye(N) + np.eye(N, k=1))
        avg[-1, -1] = 1.0
        self.L = np.tril(np.ones((N, N)))
        self.T = self.L @ avg
        D = (np.eye(N) - np.eye(N, k=-1))[1:]  # changes within the plan
        self.W = np.kron(np.eye(N), np.diag([g.q_along, g.q_cross]))
        self._w_col = np.diag(self.W).copy()[:, None]  # W @ X as a row scaling: same bits
        self._eye = np.eye(n)
        self._const = 2.0 * (np.kron(np.eye(N), np.diag([g.r_airspeed, g.r_course]))
                             + np.kron(D.T @ D, np.diag([g.s_airspeed, g.s_course])))
        self._rows, self._cols = upper_pattern(n)
        self._upper_flat = self._rows * n + self._cols  # H[rows, cols] as one take
        # rows: v_m (airspeed range, course deviation bound), then changes m = 1..N-1
        self.A = A = sp.csc_matrix(np.vstack([np.eye(n), np.kron(D, np.eye(2))]))
        self.m = A.shape[0]
        self.lo = np.full(self.m, -OSQP_INFTY)
        self.hi = np.full(self.m, OSQP_INFTY)
        self.lo[1:n:2], self.hi[1:n:2] = -self.course_dev_max, self.course_dev_max
        dv = limits.airspeed_rate_max_mps2 * self.tp
        self.lo[n::2], self.hi[n::2] = -dv, dv
        # the stage errors with v = 0 and the correction frozen are linear in
        # z = (e_along, e_cross, d_along, d_cross, f_along, f_cross): step i sees
        # e + i d + i^2 / 2 f (see MfpcController._free_features)
        i = np.repeat(np.arange(1.0, N + 1), 2)
        even = np.tile([1.0, 0.0], N)
        odd = 1.0 - even
        self.free_basis = np.column_stack([even, odd, i * even, i * odd,
                                            0.5 * i * i * even, 0.5 * i * i * odd])
        # the correction's constant is k = k_basis w: a fixed basis (set by the law)
        # times a few numbers taken each sample (MFPC-L1: k2 times today's cross error;
        # MFPC-PD: today's errors and rates); None: the law has none
        self.k_basis: np.ndarray | None = None
        self.set_model(((self.tp, 0.0), (0.0, 25.0 * self.tp)))
        self.q = np.zeros(n)
        self.qp = FastQp(sp.csc_matrix((self.P_values, (self._rows, self._cols)),
                                       shape=(n, n)), self.q, A, self.lo, self.hi,
                         g.osqp_eps)

    def set_model(self, M: Mat2, Kx: np.ndarray | None = None) -> None:
        """New path-frame Phi (and correction law): new Hessian values, sent to OSQP at
        the next solve. Done once per prediction step, not every sample."""
        self.M = M
        Mm = np.array(M)
        self.Lm = _kron2(self.L, Mm)
        G = _kron2(self.T, Mm)
        if Kx is None:
            self.A_cl = self._eye
        else:
            self.A_cl = _inverse(self._eye - self.Lm @ Kx)
        G_cl = self.A_cl @ G
        WG = self._w_col * G_cl
        H = 2.0 * G_cl.T @ WG + self._const
        self.P_values = H.take(self._upper_flat)
        self._qc = 2.0 * WG.T @ self.A_cl  # q = _qc @ (c + Lm k)
        self._q_free = self._qc @ self.free_basis  # q = _q_free z + _q_k w
        self._q_k = None if self.k_basis is None else self._qc @ (self.Lm @ self.k_basis)
        # one weight (MFPC-L1): q's rows as plain floats, 7 products each (see linear_term)
        self._q_rows = (np.column_stack([self._q_free, self._q_k]).tolist()
                        if self._q_k is not None and self._q_k.shape[1] == 1 else None)
        self._p_dirty = True

    def push_model(self) -> None:
        """Hand the new Hessian to OSQP now rather than at the next solve (its KKT
        refactorisation then happens here too)."""
        if self._p_dirty:
            self.qp.update_p(self.P_values)
            self._p_dirty = False

    def linear_term(self, z: tuple[float, ...], w: tuple[float, ...] | None = None
                    ) -> np.ndarray:
        """q for the free-response features z (see free_basis) and the weights w of the
        correction's constant k = k_basis w: small products per sample instead of
        building the stage errors (the basis's products are taken once per model).

        With one weight (MFPC-L1) the ten rows of seven products are summed in plain
        floats and handed to OSQP as one array: after the 10 ms between two samples
        each numpy call runs with cold caches, and this is one call where numpy's
        products took four. The sums differ from BLAS's fused ones in the last bit,
        and the published tables are unchanged (`make check-readme`)."""
        rows = self._q_rows
        if rows is not None and w is not None:
            z0, z1, z2, z3, z4, z5 = z
            w0 = w[0]
            return np.array([a * z0 + b * z1 + c * z2 + d * z3 + e * z4 + f * z5 + g * w0
                             for a, b, c, d, e, f, g in rows])
        q = self._q_free @ np.array(z)
        return q if w is None or self._q_k is None else q + self._q_k @ np.array(w)

    def linear_term_of_errors(self, c: np.ndarray) -> np.ndarray:
        """q for stage errors c given outright (v = 0, correction frozen, plus Lm k)."""
        return self._qc @ c

    def hessian(self) -> np.ndarray:
        """The full Hessian of the last QP (for checks against a closed-form solve)."""
        H = np.zeros((self.n, self.n))
        H[self._rows, self._cols] = self.P_values
        return H + np.triu(H, 1).T

    def solve(self, q: np.ndarray, airspeed_c: float, course_step: float,
              prev: tuple[float, float]) -> tuple[float, float]:
        """First input v_0 = (airspeed, course) deviation, for the model of `set_model`.

        q: the linear term (`linear_term` or `linear_term_of_errors`); airspeed_c:
        the correction's airspeed; course_step: its course change per step (for the
        rate bound); prev: the deviation applied last (returned on failure).
        """
        lim, n = self.limits, self.n
        self.q = q
        lo, hi = self.lo, self.hi
        lo[0:n:2] = lim.airspeed_min_mps - airspeed_c
        hi[0:n:2] = lim.airspeed_max_mps - airspeed_c
        dchi = lim.course_rate_max_radps * self.tp
        lo[n + 1::2] = -dchi - course_step
        hi[n + 1::2] = dchi - course_step
        x = self.qp.solve(self.P_values if self._p_dirty else None, q, lo, hi)
        self._p_dirty = False
        if x is None:
            return prev
        values = self.qp.last_values
        return values[0], values[1]


class MfpcController(SampledController):
    """MFPC: CFDL estimate -> rolling optimisation -> plus the feedback correction."""

    def __init__(self, gains: Gains) -> None:
        g = gains.mfpc
        super().__init__(gains.limits, g.sample_period_s)
        self.g = g
        self.data = CfdlData(gains.ppd, g.prediction_step_s)
        self.opt = RollingOptimiser(g, gains.limits)
        self._dev = (0.0, 0.0)
        self._model_due: tuple[VehicleState, ReferencePoint] | None = None

    @property
    def reads_airspeed(self) -> bool:
        return self.g.predict_from_airspeed or super().reads_airspeed

    def _reset(self, state: VehicleState, reference: ReferencePoint) -> None:
        self.data.reset(state, self.command_airspeed_mps, self.command_course_rad)
        self._dev = (0.0, 0.0)
        self._model_due = None
        self._reset_correction(state, reference)

    def catch_up(self) -> None:
        """With `defer_model`, build the model the last step re-estimated (see _update)."""
        due, self._model_due = self._model_due, None
        if due is not None:
            self._set_model(*due)
            self.opt.push_model()

    def _update(self, state: VehicleState, ref: ReferencePoint,
                dt: float) -> tuple[float, float]:
        tp = self.g.prediction_step_s
        if self._model_due is not None:  # the shell did not call catch_up in between
            self.catch_up()
        v_now, chi_now = self.command_airspeed_mps, self.command_course_rad
        self.data.accumulate(v_now, chi_now, dt)
        if self.data.sample(state, chi_now) or self.updates == 0:
            if self.g.defer_model and self.updates > 0:
                self._model_due = (state, ref)  # this sample flies the model it had
            else:
                self._set_model(state, ref)
        v_c, chi_c = self._correction(state, ref, dt)
        rate = self._course_rate(state, ref)
        v_from = measured_airspeed(state) if self.g.predict_from_airspeed else v_now
        x0, z = self._free_features(state, ref, (v_c - v_from, chi_c - chi_now),
                                    (rate - ref.speed_mps * ref.curvature_1pm) * tp)
        q = self.opt.linear_term(z, self._feedback_weights(state, ref, x0))
        self._dev = self.opt.solve(q, v_c, rate * tp, self._dev)
        return v_c + self._dev[0], chi_c + self._dev[1]

    def _set_model(self, state: VehicleState, ref: ReferencePoint) -> None:
        """Phi (estimated in the measured-course frame) in the reference's path frame,
        with the correction's feedback law in the prediction loop.

        Done when Phi is re-estimated, once per prediction step; in between the model,
        hence the QP's matrices, stay as they are and only its vectors change.
        """
        rel = self.data.frame_course_rad - ref.course_rad
        cr, sr = math.cos(rel), math.sin(rel)
        p11, p12, p21, p22 = self.data.ppd.phi
        self.opt.set_model(((cr * p11 - sr * p21, cr * p12 - sr * p22),
                            (sr * p11 + cr * p21, sr * p12 + cr * p22)),
                           self._feedback_matrix(state, ref))

    def _free_features(self, state: VehicleState, ref: ReferencePoint,
                       jump: tuple[float, float], f_rel: float) -> tuple[
                           tuple[float, float, float, float], tuple[float, ...]]:
        """Today's path-frame error and its rate (x0), and the features z of the stage
        errors p(k+i) - p_ref(k+i) = e + i d + i^2 / 2 f, i = 1..N, for v = 0 with the
        correction's feedback frozen (the sum over steps m < i of the ramp (m + 1/2) f
        is i^2 / 2 f).

        In the frame that turns with the reference: a vehicle holding its course
        relative to the reference's keeps its increments, the reference's own are
        (V_ref Tp, 0); f_rel is the correction's course change per step beyond the
        reference's (zero when it turns at the reference's rate).
        """
        tp = self.g.prediction_step_s
        (m11, m12), (m21, m22) = self.opt.M
        c, s = math.cos(ref.course_rad), math.sin(ref.course_rad)
        en, ee = state.north_m - ref.north_m, state.east_m - ref.east_m
        ea, ec = en * c + ee * s, -en * s + ee * c
        vn, ve = state.vn_mps - ref.vn_mps, state.ve_mps - ref.ve_mps
        ra, rc = vn * c + ve * s, -vn * s + ve * c  # error rates
        # increments per step: measured, minus the reference's, plus the jump to u_c
        da = ra * tp + m11 * jump[0] + m12 * jump[1]
        dc = rc * tp + m21 * jump[0] + m22 * jump[1]
        return (ea, ec, ra, rc), (ea, ec, da, dc, m12 * f_rel, m22 * f_rel)

    def _feedback_matrix(self, state: VehicleState, ref: ReferencePoint) -> np.ndarray | None:
        """Kx of the correction's law du_c = Kx x + k over the horizon (None: open loop)."""
        return None

    def _feedback_weights(self, state: VehicleState, ref: ReferencePoint,
                          x0: tuple[float, float, float, float]) -> tuple[float, ...] | None:
        """w of that law's constant k = opt.k_basis w, from today's error and rate
        x0 = (along, cross, rates); None when the law has none."""
        return None

    @abstractmethod
    def _reset_correction(self, state: VehicleState, reference: ReferencePoint) -> None: ...

    @abstractmethod
    def _course_rate(self, state: VehicleState, ref: ReferencePoint) -> float:
        """Course rate (rad/s) the correction's command will keep on its own."""

    @abstractmethod
    def _correction(self, state: VehicleState, ref: ReferencePoint,
                    dt: float) -> tuple[float, float]:
        """The feedback correction's command (airspeed, unwrapped course)."""

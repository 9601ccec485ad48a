"""Learned corrections applied inside the filter, at every step, before the EKF
equations use their inputs (the ``SlamModel.correction`` interface).

:class:`Correction` has up to six parts, each switched on in the config
(``net.motion``, ``net.lag``, ``net.measurement``, ``net.range_bearing``,
``net.hetero``); a part that is off is ``None`` in the pytree, so the structure
itself records what was trained.

* motion: ``u' = u (1 + w) + (c + mlp([u / u_in, dt / dt_in])) * u_out`` -- a
  per-control gain ``1 + w`` and offset ``c u_out`` (explicit affine terms, so a
  speed scale error and a steering bias are exactly representable) plus an MLP
  residual (``net.residual``) whose last layer starts at zero and has no bias (the
  offset already is one); with the residual on, the affine terms are not the whole
  correction (the report gives the affine part). ``net.affine`` picks the affine terms
  (masks: a masked parameter gets no gradient and stays 0);
* lag: a first-order lag on the corrected controls, ``u_eff <- (1 - a) u_eff +
  a u'`` with ``a = dt / (tau + dt)``, ``tau = exp(log_tau)`` (> 0) [s]; the lag
  state ``(u_eff, started)`` is the scan's aux (the first step with ``dt > 0``
  starts it at ``u'``, so a re-initialised window does not ramp up from zero);
* measurement: ``range' = range (1 + w_r) + (c_r + mlp_r) r_out``, ``bearing' =
  bearing (1 + w_b) + (c_b + mlp_b) b_out``, MLP input ``[range / r_in, sin b, cos b]``;
* range_bearing (degree K): ``range' <- range' + range sum_k a_k (bearing / b_in)^k``,
  k = 1..K -- a range scale that depends on where the landmark is in the sensor's
  field of view (UTIAS: the camera's range, taken from the landmark's apparent size,
  reads ~3 % long at the image centre and ~10 % short at +-30 deg, on every robot);
  the polynomial is of the measured bearing, ``b_in`` its RMS spread;
* hetero: per-step std multipliers ``exp(mlp(...))`` for the control noise (from
  ``[u / u_in, dt / dt_in]``) and for the measurement noise (from the observation).

Every parameter starts at the identity: ``w = c = 0``, every MLP's last layer 0, so
an untrained correction reproduces the plain filter exactly (``lag`` is the one
exception: ``tau`` starts at ``net.lag_init_s``).

Input box (static, ``net.clip_inputs``): every MLP sees its inputs clipped to the range
they had in the training data (``box``: controls, dt, range, bearing), so that on data
beyond it (a sharper turn, a faster drive, a longer range than any seen in training) a
residual or a noise scale holds its value at the edge instead of extrapolating a tanh
net that was never fitted there. The affine terms, the lag and the range-bearing
polynomial see the raw inputs. The residuals see the raw controls / observations, so on
the data the box was taken from the clip is the identity and their training is
unchanged; the noise nets see the corrected ones (``SlamModel.control_cov`` /
``meas_cov``), which training moves a little past the raw range, so with ``hetero`` the
clip also changes the training slightly near the edges.

Scales (static): ``u_in``, ``dt_in``, ``r_in`` normalise the MLP inputs (RMS of
the training data, see :func:`input_scales`); ``u_out``, ``z_out`` are the units
of the offsets and residuals, by default the same RMS values (bearing: its RMS
spread ``b_in``), so that one unit of a gain and one unit of an offset move a
typical input by the same amount (Adam moves every parameter by ~lr per step).

Sign convention (simulator: ``measured = true (1 + scale_error) + bias``): the
correction learns ``true ~ (measured - bias) / (1 + scale_error)``, i.e. gain
``g = 1/(1 + s)`` and offset ``o = -b g``; :func:`learned_values` reports the
equivalent injected ``s = 1/g - 1`` and ``b = -o/g`` in natural units.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence as Seq

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from dslam.models.base import AbstractCorrection, NoCorrection, has_correction
from dslam.models.motion import make_motion

CONTROL_NAMES = {"ackermann": ("speed", "steer"), "unicycle": ("v", "omega"), "se2": ("dx", "dy", "dtheta")}
CONTROL_UNITS = {"ackermann": ("m/s", "deg"), "unicycle": ("m/s", "deg/s"), "se2": ("m", "m", "deg")}


def zero_mlp(in_size: int, out_size: int, width: int, depth: int, key, dtype, final_bias: bool = True) -> eqx.nn.MLP:
    """tanh MLP whose last layer is zero: outputs exactly 0 at init. ``final_bias=False``
    for residuals next to an explicit offset (which would duplicate it exactly)."""
    mlp = eqx.nn.MLP(
        in_size, out_size, width, depth, activation=jnp.tanh, use_final_bias=final_bias, key=key, dtype=dtype
    )
    last = mlp.layers[-1]
    mlp = eqx.tree_at(lambda m: m.layers[-1].weight, mlp, jnp.zeros_like(last.weight))
    if final_bias:
        mlp = eqx.tree_at(lambda m: m.layers[-1].bias, mlp, jnp.zeros_like(last.bias))
    return mlp


class Correction(AbstractCorrection):
    """Neural / affine correction of the filter's inputs (see the module docstring).

    Array fields are ``None`` when their part is switched off.
    """

    u_gain: Optional[jnp.ndarray]  # (U,) w: gain 1 + w
    u_offset: Optional[jnp.ndarray]  # (U,) c: offset c * u_out
    u_net: Optional[eqx.nn.MLP]  # (U + 1) -> U residual (units of u_out)
    log_tau: Optional[jnp.ndarray]  # () lag time constant log [s]
    z_gain: Optional[jnp.ndarray]  # (2,)
    z_offset: Optional[jnp.ndarray]  # (2,) units of z_out
    z_net: Optional[eqx.nn.MLP]  # 3 -> 2 residual (units of z_out)
    q_net: Optional[eqx.nn.MLP]  # (U + 1) -> U log control-noise std multipliers
    r_net: Optional[eqx.nn.MLP]  # 3 -> 2 log measurement-noise std multipliers
    z_rb: Optional[jnp.ndarray]  # (K,) range scale polynomial in bearing / b_in (k = 1..K)
    u_gain_mask: tuple = eqx.field(static=True)  # (U,) 1.0 where the gain is used (net.affine)
    u_offset_mask: tuple = eqx.field(static=True)
    u_in: tuple = eqx.field(static=True)
    dt_in: float = eqx.field(static=True)
    r_in: float = eqx.field(static=True)
    u_out: tuple = eqx.field(static=True)
    z_out: tuple = eqx.field(static=True)
    b_in: float = eqx.field(static=True, default=1.0)
    control: str = eqx.field(static=True, default="ackermann")
    angular: tuple = eqx.field(static=True, default=(1,))
    # ((u_lo (U,), u_hi (U,)), (dt_lo, dt_hi), (r_lo, r_hi), (b_lo, b_hi)) in raw units, or None
    # (no clipping); the range and bearing spans are None without training observations
    box: Optional[tuple] = eqx.field(static=True, default=None)

    # ---------------------------------------------------------------- features
    def _u_features(self, u, dt):
        """(U + 1,) MLP input of the controls ``u`` (U,) and the step ``dt`` ()."""
        if self.box is not None:
            (u_lo, u_hi), (dt_lo, dt_hi) = self.box[0], self.box[1]
            u = jnp.clip(u, jnp.asarray(u_lo, u.dtype), jnp.asarray(u_hi, u.dtype))
            dt = jnp.clip(dt, dt_lo, dt_hi)
        s = jnp.asarray(self.u_in, u.dtype)
        return jnp.concatenate([u / s, jnp.reshape(dt / self.dt_in, (1,))])

    def _z_features(self, z):
        """(3,) MLP input of one observation ``z`` (2,): range / r_in, sin and cos of the bearing."""
        r, b = z[0], z[1]
        if self.box is not None and self.box[2] is not None:
            (r_lo, r_hi), (b_lo, b_hi) = self.box[2], self.box[3]
            r, b = jnp.clip(r, r_lo, r_hi), jnp.clip(b, b_lo, b_hi)
        return jnp.stack([r / self.r_in, jnp.sin(b), jnp.cos(b)])

    # ---------------------------------------------------------------- interface
    def init_aux(self, dtype):
        if self.log_tau is None:
            return ()
        U = len(self.u_in)
        return (jnp.zeros(U, dtype), jnp.zeros((), dtype))

    def corrected_controls(self, u, dt):
        """Affine + MLP control correction (no lag)."""
        if self.u_gain is None:
            return u
        out = jnp.asarray(self.u_out, u.dtype)
        r = self.u_offset * jnp.asarray(self.u_offset_mask, u.dtype)
        if self.u_net is not None:
            r = r + self.u_net(self._u_features(u, dt))
        return u * (1.0 + self.u_gain * jnp.asarray(self.u_gain_mask, u.dtype)) + r * out

    def controls(self, u, dt, aux):
        uc = self.corrected_controls(u, dt)
        if self.log_tau is None:
            return uc, aux
        u_eff, started = aux
        tau = jnp.exp(self.log_tau)
        a = dt / jnp.maximum(tau + dt, 1e-30)  # 0 on no-op steps (dt = 0)
        prev = jnp.where(started > 0, u_eff, uc)
        new = (1.0 - a) * prev + a * uc
        started = jnp.where(dt > 0, jnp.ones_like(started), started)
        new = jnp.where(started > 0, new, u_eff)
        return new, (new, started)

    def controls_sequence(self, u, dt, valid, aux):
        """:meth:`controls` over a sequence (N steps) without a sequential loop: the lag is a
        first-order linear recurrence u_k = A_k u_(k-1) + b_k, composed with
        ``lax.associative_scan`` (equal to the step-by-step recursion to rounding)."""
        uc = jax.vmap(self.corrected_controls)(u, dt)
        if self.log_tau is None:
            return uc, aux
        u_eff0, started0 = aux
        tau = jnp.exp(self.log_tau)
        a = (dt / jnp.maximum(tau + dt, 1e-30))[:, None]  # (N, 1)
        moving = valid & (dt > 0)
        after = (started0 > 0) | (jnp.cumsum(moving) > 0)  # started after step k
        before = jnp.concatenate([jnp.reshape(started0 > 0, (1,)), after[:-1]])[:, None]
        one = jnp.ones_like(a)
        run = valid[:, None] & before  # the lag runs: (1 - a) u + a uc
        first = valid[:, None] & ~before & (dt[:, None] > 0)  # the first move: uc
        A = jnp.where(run, 1.0 - a, jnp.where(first, 0.0 * a, one))
        b = jnp.where(run, a * uc, jnp.where(first, (1.0 - a) * uc + a * uc, 0.0 * uc))

        def compose(e1, e2):  # e1 earlier: u -> A2 (A1 u + b1) + b2
            return e2[0] * e1[0], e2[0] * e1[1] + e2[1]

        A_cum, b_cum = lax.associative_scan(compose, (A, b))
        u_eff = A_cum * u_eff0[None, :] + b_cum
        return u_eff, (u_eff[-1], after[-1].astype(started0.dtype))

    def range_scale(self, bearing):
        """``sum_k a_k (bearing / b_in)^k`` (0 with the part off); any shape."""
        if self.z_rb is None:
            return jnp.zeros_like(bearing)
        x = bearing / self.b_in
        acc = jnp.zeros_like(bearing)
        for a in self.z_rb[::-1]:  # Horner: x (a_1 + x (a_2 + ...))
            acc = (acc + a) * x
        return acc

    def observations(self, z):
        """(M, 2) corrected observations (padded slots are transformed too; they stay masked)."""
        if self.z_gain is None and self.z_rb is None:
            return z
        if self.z_gain is not None:
            out = jnp.asarray(self.z_out, z.dtype)

            def one(zi):
                r = self.z_offset
                if self.z_net is not None:
                    r = r + self.z_net(self._z_features(zi))
                return zi * (1.0 + self.z_gain) + r * out

            zc = jax.vmap(one)(z)
        else:
            zc = z
        if self.z_rb is not None:
            zc = zc.at[:, 0].add(z[:, 0] * self.range_scale(z[:, 1]))
        return zc

    def control_scales(self, u, dt):
        if self.q_net is None:
            return jnp.ones(len(self.u_in), u.dtype)
        return jnp.exp(self.q_net(self._u_features(u, dt)))

    def meas_scales(self, z):
        if self.r_net is None:
            return jnp.ones(2, z.dtype)
        return jnp.exp(self.r_net(self._z_features(z)))


# ------------------------------------------------------------------------ construction


def input_scales(seqs: Seq, cfg=None) -> dict:
    """Input normalisers from training sequences: RMS control per dimension (steps with
    dt > 0), median dt, RMS range of the real observations; and the inputs' ranges for
    the MLPs' input box (:func:`input_box`): ``u_lo``/``u_hi`` (U,) and ``dt_span`` over
    every step, ``r_span``/``b_span`` over the real observations (None where there is
    no data). Plain floats and lists (JSON-able)."""
    us, dts, rs, bs, u_all, dt_all = [], [], [], [], [], []
    for seq in seqs:
        st = seq.steps
        moving = np.asarray(st.dt) > 0
        us.append(np.asarray(st.u)[moving])
        dts.append(np.asarray(st.dt)[moving])
        u_all.append(np.asarray(st.u))
        dt_all.append(np.asarray(st.dt))
        rs.append(np.asarray(st.z)[..., 0][np.asarray(st.z_mask)])
        bs.append(np.asarray(st.z)[..., 1][np.asarray(st.z_mask)])
    cat = lambda a, empty: np.concatenate(a) if a else empty  # noqa: E731
    u, dt = cat(us, np.zeros((0, 1))), cat(dts, np.zeros(0))
    r, b = cat(rs, np.zeros(0)), cat(bs, np.zeros(0))
    u_all, dt_all = cat(u_all, np.zeros((0, u.shape[1]))), cat(dt_all, np.zeros(0))
    u_rms = np.sqrt(np.mean(u**2, axis=0)) if u.shape[0] else np.ones(u.shape[1])
    u_rms = np.where(np.isfinite(u_rms) & (u_rms > 1e-6), u_rms, 1.0)
    dt_med = float(np.median(dt)) if dt.size else 1.0
    r_rms = float(np.sqrt(np.mean(r**2))) if r.size else 1.0
    b_std = float(np.std(b)) if b.size else 1.0
    # the ranges are over every step (no-op steps too), so that the clip is the identity on
    # every input of the training data
    span = lambda a: [float(np.min(a)), float(np.max(a))] if a.size else None  # noqa: E731
    return {
        "u_in": [float(x) for x in u_rms],
        "dt_in": dt_med if dt_med > 0 else 1.0,
        "r_in": r_rms if r_rms > 1e-6 else 1.0,
        "b_in": b_std if b_std > 1e-6 else 1.0,
        "u_lo": [float(x) for x in u_all.min(axis=0)] if u_all.shape[0] else None,
        "u_hi": [float(x) for x in u_all.max(axis=0)] if u_all.shape[0] else None,
        "dt_span": span(dt_all),
        "r_span": span(r),
        "b_span": span(b),
    }


BOX_KEYS = ("u_lo", "u_hi", "dt_span", "r_span", "b_span")


def input_box(scales: dict, source: str = "the correction scales") -> tuple:
    """The :class:`Correction` ``box`` from :func:`input_scales`' ranges (``net.clip_inputs``).
    ``r_span``/``b_span`` may be None (no training observations: the observation features
    are then not clipped). Scales without the ranges (a checkpoint written before
    ``net.clip_inputs`` existed) are a ValueError naming ``source``."""
    missing = [k for k in BOX_KEYS if k not in scales]
    if missing or scales["u_lo"] is None:
        raise ValueError(
            f"net.clip_inputs: {source} have no training input ranges ({', '.join(missing or ['u_lo'])}"
            f"; a checkpoint written before net.clip_inputs existed): retrain, or set "
            f"net.clip_inputs=false to run it as it was trained"
        )
    opt = lambda k: None if scales[k] is None else tuple(scales[k])  # noqa: E731
    return ((tuple(scales["u_lo"]), tuple(scales["u_hi"])), tuple(scales["dt_span"]), opt("r_span"), opt("b_span"))


def output_scales(scales: dict) -> dict:
    """Default units of the offsets / residuals: the input RMS values."""
    return {"u_out": list(scales["u_in"]), "z_out": [scales["r_in"], scales.get("b_in", 1.0)]}


def any_part(net_cfg) -> bool:
    return bool(net_cfg.motion or net_cfg.measurement or net_cfg.hetero or net_cfg.lag or net_cfg.range_bearing)


def make_correction(cfg, scales: dict, key, dtype=jnp.float64) -> AbstractCorrection:
    """The :class:`Correction` of ``cfg.net`` (None if every part is off).

    ``scales``: :func:`input_scales` (``u_in``, ``dt_in``, ``r_in``, ``b_in``), optionally
    with ``u_out``/``z_out`` (default :func:`output_scales`). ``key`` initialises the MLPs.
    """
    net = cfg.net
    if not any_part(net):
        return NoCorrection()
    motion = make_motion(cfg.motion)
    U = motion.control_dim
    sc = dict(output_scales(scales), **scales)
    if len(sc["u_in"]) != U or len(sc["u_out"]) != U:
        raise ValueError(
            f"correction scales have {len(sc['u_in'])} controls; motion model {cfg.motion.model!r} has {U}"
        )
    k_u, k_z, k_q, k_r = jax.random.split(key, 4)
    lin = [0.0 if i in motion.angular_controls else 1.0 for i in range(U)]
    gain_mask, offset_mask = {
        "both": ([1.0] * U, [1.0] * U),
        "gain": ([1.0] * U, [0.0] * U),
        "offset": ([0.0] * U, [1.0] * U),
        "physical": (lin, [1.0 - x for x in lin]),
    }[net.affine]
    W, D = net.width, net.depth
    zeros = lambda n: jnp.zeros(n, dtype)  # noqa: E731
    return Correction(
        u_gain=zeros(U) if net.motion else None,
        u_offset=zeros(U) if net.motion else None,
        u_net=zero_mlp(U + 1, U, W, D, k_u, dtype, False) if net.motion and net.residual else None,
        log_tau=jnp.asarray(math.log(net.lag_init_s), dtype) if net.lag else None,
        z_gain=zeros(2) if net.measurement else None,
        z_offset=zeros(2) if net.measurement else None,
        z_net=zero_mlp(3, 2, W, D, k_z, dtype, False) if net.measurement and net.residual else None,
        q_net=zero_mlp(U + 1, U, W, D, k_q, dtype) if net.hetero else None,
        r_net=zero_mlp(3, 2, W, D, k_r, dtype) if net.hetero else None,
        z_rb=zeros(net.range_bearing) if net.range_bearing else None,
        b_in=float(sc.get("b_in", 1.0)),
        u_gain_mask=tuple(gain_mask),
        u_offset_mask=tuple(offset_mask),
        u_in=tuple(float(x) for x in sc["u_in"]),
        dt_in=float(sc["dt_in"]),
        r_in=float(sc["r_in"]),
        u_out=tuple(float(x) for x in sc["u_out"]),
        z_out=tuple(float(x) for x in sc["z_out"]),
        control=cfg.motion.model,
        angular=tuple(motion.angular_controls),
        box=input_box(sc) if net.clip_inputs else None,
    )


def correction_scales(c: Optional[AbstractCorrection]) -> Optional[dict]:
    """The static scales of a correction (what :func:`make_correction` needs to rebuild it); None
    for none (``None`` or :class:`~dslam.models.base.NoCorrection`)."""
    if c is None or isinstance(c, NoCorrection):
        return None
    out = {
        "u_in": list(c.u_in),
        "dt_in": c.dt_in,
        "r_in": c.r_in,
        "b_in": c.b_in,
        "u_out": list(c.u_out),
        "z_out": list(c.z_out),
    }
    if c.box is not None:
        (u_lo, u_hi), dt_span, r_span, b_span = c.box
        out.update(
            u_lo=list(u_lo),
            u_hi=list(u_hi),
            dt_span=list(dt_span),
            r_span=None if r_span is None else list(r_span),
            b_span=None if b_span is None else list(b_span),
        )
    return out


# ------------------------------------------------------------------------ reports


def learned_values(model) -> dict:
    """Learned parameters in natural units (JSON-able): noise stds, affine terms with
    their equivalent injected scale error / bias, lag tau, hetero flag."""
    out = {"noise": model.noise.stds()}
    c = model.correction
    if not has_correction(model):
        return out
    deg = 180.0 / math.pi
    names = CONTROL_NAMES.get(c.control, tuple(f"u{i}" for i in range(len(c.u_in))))
    units = CONTROL_UNITS.get(c.control, ("",) * len(c.u_in))
    if c.u_gain is not None:
        g = 1.0 + np.asarray(c.u_gain, np.float64) * np.asarray(c.u_gain_mask)
        o = np.asarray(c.u_offset, np.float64) * np.asarray(c.u_offset_mask) * np.asarray(c.u_out)
        mot = {}
        for i, n in enumerate(names):
            f = deg if i in c.angular else 1.0
            mot[n] = {
                "gain": float(g[i]),
                "offset": float(o[i] * f),
                "unit": units[i],
                "equiv_scale_error": float(1.0 / g[i] - 1.0),
                "equiv_bias": float(-o[i] / g[i] * f),
            }
        out["motion"] = mot
    if c.log_tau is not None:
        out["lag_tau_s"] = float(np.exp(np.asarray(c.log_tau, np.float64)))
    if c.z_gain is not None:
        g = 1.0 + np.asarray(c.z_gain, np.float64)
        o = np.asarray(c.z_offset, np.float64) * np.asarray(c.z_out)
        out["measurement"] = {
            "range": {
                "gain": float(g[0]),
                "offset": float(o[0]),
                "unit": "m",
                "equiv_scale_error": float(1.0 / g[0] - 1.0),
                "equiv_bias": float(-o[0] / g[0]),
            },
            "bearing": {
                "gain": float(g[1]),
                "offset": float(o[1] * deg),
                "unit": "deg",
                "equiv_scale_error": float(1.0 / g[1] - 1.0),
                "equiv_bias": float(-o[1] / g[1] * deg),
            },
        }
    if c.z_rb is not None:
        at = (-30.0, -15.0, 0.0, 15.0, 30.0)
        scale = np.asarray(c.range_scale(jnp.asarray(np.radians(at), c.z_rb.dtype)), np.float64)
        out["range_bearing"] = {
            "coefficients": [float(a) for a in np.asarray(c.z_rb, np.float64)],
            "bearing_unit_deg": float(np.degrees(c.b_in)),
            "range_scale_at_deg": {f"{a:+.0f}": float(1.0 + x) for a, x in zip(at, scale)},
        }
    out["hetero"] = c.q_net is not None
    return out


def key_values(model) -> dict:
    """A few scalars for the progress line / train_log.csv (flat name -> float)."""
    v = learned_values(model)
    out = {}
    c = model.correction
    for i, (n, d) in enumerate(v.get("motion", {}).items()):
        if c.u_gain_mask[i]:
            out[f"{n}_scale_err"] = d["equiv_scale_error"]
        if c.u_offset_mask[i]:
            out[f"{n}_bias"] = d["equiv_bias"]
    if "lag_tau_s" in v:
        out["lag_tau_s"] = v["lag_tau_s"]
    for n, d in v.get("measurement", {}).items():
        out[f"{n}_bias"] = d["equiv_bias"]
    for a, x in v.get("range_bearing", {}).get("range_scale_at_deg", {}).items():
        if a in ("+0", "+30", "-30"):
            out[f"range_scale_{a}deg"] = x
    ns = v["noise"]
    ang = tuple(getattr(model.motion, "angular_controls", ()))
    for i, s in enumerate(ns["control_std"]):
        out[f"control_std{i}"] = s * (180.0 / math.pi if i in ang else 1.0)
    out["range_std_m"] = ns["range_std_m"]
    out["bearing_std_deg"] = ns["bearing_std_deg"]
    return out

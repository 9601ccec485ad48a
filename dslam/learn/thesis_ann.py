"""The 2014 thesis's back-propagation "correction" network, reproduced and evaluated honestly.

The thesis (see ``shared/thesis/README.md``) fitted MATLAB ``feedforwardnet(30, 'trainrp')``
-- one hidden layer of 30 sigmoid units, a linear output layer, resilient back-propagation
(Rprop), up to 50,000 epochs, goal 0.001, performance ``msereg`` -- as
``net = train(net, landmarks, result)`` and reported ``OUT = net(landmarks)``: the inputs were
the TRUE beacon coordinates, the targets the SLAM estimates, and the output was evaluated on
the same 15 beacons.  A robot does not have the true map, so that "correction" cannot be used;
this module reproduces it (:func:`thesis_protocol`) and sets it beside protocols that can be
judged: leave-one-beacon-out with SLAM estimates as input (:func:`loo_protocol`) and
simulator-to-car-park transfer (:func:`sim_to_real_protocol`).

What is reproduced of MATLAB's ``feedforwardnet``/``train``/``trainrp``:

* ``mapminmax`` on inputs and targets to [-1, 1], fitted on the training data only
  (:class:`MapMinMax`);
* hidden transfer function ``tansig`` (MATLAB's "hyperbolic tangent sigmoid", the
  ``feedforwardnet`` default; ``activation="logsig"`` gives the logistic sigmoid), output
  ``purelin``;
* Nguyen-Widrow initialisation of the hidden layer (``initnw``; uniform [-1, 1] for the
  linear output layer, as ``initnw`` does for ``purelin``);
* ``trainrp``'s Rprop (delta0 0.07, delt_inc 1.2, delt_dec 0.5, deltamax 50, no
  weight-backtracking) as an optax ``GradientTransformation`` (:func:`matlab_rprop`);
  ``optax.rprop`` (0.2.9) is not used because its update lags one step behind the gradient
  (its ``scale_by_rprop`` emits the previous step's update, the first update is all zeros;
  google-deepmind/optax pull request #1725);
* performance ``msereg``: ``perf = ratio * mse + (1 - ratio) * msw``, mse over the outputs
  in the targets' original units (MATLAB's default ``normalization = 'none'``), msw the mean
  square of all weights and biases; stopping at ``perf <= goal``, at gradient norm
  ``< min_grad`` (trainrp default 1e-5) or at ``epochs``.

Not reproduced: ``train``'s default random 70/15/15 train/validation/test division with
validation stopping (``max_fail = 6``); with 15 points the thesis's published outputs (the SLAM
map to within ~4 mm) are consistent with fitting all 15, which is what is done here.

All functions are pure; randomness comes only from explicit PRNG keys.  The public entry
points run in float64 (``import dslam`` switches ``jax_enable_x64`` on; they ask for it again when
called, with :func:`dslam.device.enable_x64`).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from dslam.device import enable_x64

__all__ = [
    "MapMinMax",
    "ThesisANN",
    "matlab_rprop",
    "fit_thesis_ann",
    "fit_thesis_ann_batch",
    "predict",
    "msereg",
    "error_metrics",
    "thesis_half_sq_errors",
    "thesis_protocol",
    "loo_protocol",
    "sim_to_real_protocol",
    "STOP_REASONS",
]

STOP_REASONS = {1: "goal", 2: "min_grad", 3: "epochs"}
_ACTIVATIONS = {"tansig": jnp.tanh, "logsig": jax.nn.sigmoid}
# MATLAB's active input range of each transfer function (used by initnw).
_ACTIVE_RANGE = {"tansig": (-2.0, 2.0), "logsig": (-4.0, 4.0)}


def _ensure_x64() -> None:
    if not jax.config.jax_enable_x64:
        enable_x64()


def _f64(a) -> jax.Array:
    return jnp.asarray(a, dtype=jnp.float64)


# --------------------------------------------------------------------------- normaliser
class MapMinMax(eqx.Module):
    """MATLAB ``mapminmax``: per-column affine map of [xmin, xmax] onto [-1, 1].

    Fields: ``xmin`` (D,), ``xmax`` (D,).  A constant column (xmax == xmin) is only shifted
    (gain 1), as MATLAB passes such rows through unscaled.
    """

    xmin: jax.Array
    xmax: jax.Array

    @staticmethod
    def fit(x: jax.Array) -> "MapMinMax":
        """x (N, D) -> normaliser fitted on those N rows."""
        x = jnp.asarray(x)
        return MapMinMax(jnp.min(x, axis=0), jnp.max(x, axis=0))

    def _gain(self) -> jax.Array:
        rng = self.xmax - self.xmin
        return jnp.where(rng > 0, 2.0 / jnp.where(rng > 0, rng, 1.0), 1.0)

    def apply(self, x: jax.Array) -> jax.Array:
        """x (..., D) -> normalised (..., D), in [-1, 1] on the fitted data."""
        return (x - self.xmin) * self._gain() - 1.0

    def reverse(self, y: jax.Array) -> jax.Array:
        """normalised y (..., D) -> original units (..., D)."""
        return (y + 1.0) / self._gain() + self.xmin


# --------------------------------------------------------------------------- network
class _Net(eqx.Module):
    """The bare 2-layer network in normalised space.

    w1 (H, D_in), b1 (H,), w2 (D_out, H), b2 (D_out,); hidden ``activation`` ("tansig" or
    "logsig"), linear output.
    """

    w1: jax.Array
    b1: jax.Array
    w2: jax.Array
    b2: jax.Array
    activation: str = eqx.field(static=True, default="tansig")

    def __call__(self, xn: jax.Array) -> jax.Array:
        """xn (..., D_in) normalised -> (..., D_out) normalised."""
        h = _ACTIVATIONS[self.activation](xn @ self.w1.T + self.b1)
        return h @ self.w2.T + self.b2


class ThesisANN(eqx.Module):
    """``feedforwardnet(hidden)``: mapminmax -> hidden sigmoid layer -> linear -> reverse mapminmax.

    Fields: ``net`` (:class:`_Net`, 2 -> ``hidden`` -> 2), ``x_norm`` and ``y_norm``
    (:class:`MapMinMax`, fitted on the training inputs / targets).
    """

    net: _Net
    x_norm: MapMinMax
    y_norm: MapMinMax

    @property
    def hidden(self) -> int:
        return int(self.net.w1.shape[-2])

    def __call__(self, x: jax.Array) -> jax.Array:
        """x (..., 2) in metres -> (..., 2) in metres."""
        return self.y_norm.reverse(self.net(self.x_norm.apply(x)))


def predict(model: ThesisANN, x) -> jax.Array:
    """Network output for inputs x (N, 2) (or (2,)) -> (N, 2) (or (2,)), original units."""
    return model(jnp.asarray(x, dtype=model.net.w1.dtype))


def _key_bits(keys) -> np.ndarray:
    """PRNG keys (B,) (typed) or (B, 2) (raw uint32) -> their raw bits as numpy (B, k)."""
    keys = jnp.asarray(keys) if not isinstance(keys, jax.Array) else keys
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        keys = jax.random.key_data(keys)
    return np.asarray(keys, dtype=np.uint32).reshape(keys.shape[0], -1)


def _init_net(key_bits: np.ndarray, d_in: int, d_out: int, hidden: int, activation: str) -> _Net:
    """MATLAB ``initnw`` for inputs already in [-1, 1]: Nguyen-Widrow hidden layer (row
    directions random, magnitude 0.7·H^(1/D_in), biases spread over [-mag, mag], then mapped
    to the transfer function's active input range), uniform [-1, 1] output layer.

    key_bits: the raw bits of one JAX PRNG key; the draws use numpy's PCG64 seeded from
    them, so the key alone fixes the initial weights (and no threefry program is compiled).
    """
    rng = np.random.default_rng(np.asarray(key_bits, dtype=np.uint32).tolist())
    mag = 0.7 * hidden ** (1.0 / d_in)
    wdir = rng.uniform(-1.0, 1.0, size=(hidden, d_in))
    wdir /= np.linalg.norm(wdir, axis=1, keepdims=True)
    w1 = mag * wdir
    b1 = np.zeros(1) if hidden == 1 else mag * np.linspace(-1.0, 1.0, hidden) * np.sign(w1[:, 0])
    lo, hi = _ACTIVE_RANGE[activation]
    half, mid = 0.5 * (hi - lo), 0.5 * (hi + lo)
    w1, b1 = half * w1, half * b1 + mid
    w2 = rng.uniform(-1.0, 1.0, size=(d_out, hidden))
    b2 = rng.uniform(-1.0, 1.0, size=(d_out,))
    return _Net(*(jnp.asarray(a, dtype=jnp.float64) for a in (w1, b1, w2, b2)), activation)


# --------------------------------------------------------------------------- optimiser
class MatlabRpropState(NamedTuple):
    step_sizes: optax.Updates  # per-parameter delta
    prev_grads: optax.Updates  # gradient of the previous epoch (0 at the start)


def matlab_rprop(
    delta0: float = 0.07, delt_inc: float = 1.2, delt_dec: float = 0.5, deltamax: float = 50.0
) -> optax.GradientTransformation:
    """MATLAB ``trainrp`` Rprop as an optax transformation (returns the descent update).

    Per parameter: delta *= delt_inc if g·g_prev > 0, delt_dec if < 0, 1 if == 0; delta is
    capped at deltamax; update = -delta·sign(g); g_prev = g (no weight-backtracking, no
    zeroing after a sign change, no lower bound on delta).
    """

    def init_fn(params):
        return MatlabRpropState(
            jax.tree.map(lambda p: jnp.full_like(p, delta0), params),
            jax.tree.map(jnp.zeros_like, params),
        )

    def update_fn(grads, state, params=None):
        del params

        def new_delta(g, gp, d):
            gg = g * gp
            factor = jnp.where(gg > 0, delt_inc, jnp.where(gg < 0, delt_dec, 1.0))
            return jnp.minimum(d * factor, deltamax)

        deltas = jax.tree.map(new_delta, grads, state.prev_grads, state.step_sizes)
        updates = jax.tree.map(lambda g, d: -d * jnp.sign(g), grads, deltas)
        return updates, MatlabRpropState(deltas, grads)

    return optax.GradientTransformation(init_fn, update_fn)


# --------------------------------------------------------------------------- training
def msereg(net: _Net, xn: jax.Array, t: jax.Array, y_norm: MapMinMax, reg_ratio: float) -> tuple[jax.Array, jax.Array]:
    """MATLAB ``msereg``: (perf, mse) with perf = ratio·mse + (1 − ratio)·msw.

    xn (N, D_in) normalised inputs, t (N, D_out) targets in original units; mse is the mean
    over all N·D_out squared output errors in original units, msw the mean square of all
    weights and biases.
    """
    y = y_norm.reverse(net(xn))
    mse = jnp.mean((y - t) ** 2)
    leaves = jax.tree.leaves(net)
    msw = sum(jnp.sum(w**2) for w in leaves) / sum(w.size for w in leaves)
    return reg_ratio * mse + (1.0 - reg_ratio) * msw, mse


def _train_one(
    net0: _Net,
    xn: jax.Array,
    t: jax.Array,
    y_norm: MapMinMax,
    *,
    epochs: int,
    goal: float,
    reg_ratio: float,
    min_grad: float,
    delta0: float,
):
    """One trainrp run.  Returns (net, perf_hist (epochs+1,), mse_hist (epochs+1,),
    n_epochs (), stop_reason ()); histories are NaN after the stop."""
    # Parameters travel as one flat vector (fewer, larger ops: faster compiles and epochs).
    theta0, unravel = ravel_pytree(net0)
    opt = matlab_rprop(delta0=delta0)
    loss = lambda th: msereg(unravel(th), xn, t, y_norm, reg_ratio)
    vg = jax.value_and_grad(loss, has_aux=True)

    # A fixed-length scan (the stop is a mask): a vmapped while_loop would select over the
    # whole carried history every epoch, which is far slower than the wasted epochs.
    def step(c, _):
        th, ost, k, reason = c
        (perf, mse), g = vg(th)
        gnorm = jnp.sqrt(jnp.sum(g**2))
        running = reason == 0
        new_reason = jnp.where(perf <= goal, 1, jnp.where(gnorm < min_grad, 2, jnp.where(k >= epochs, 3, 0))).astype(
            jnp.int32
        )
        reason = jnp.where(running, new_reason, reason)
        go = reason == 0
        upd, ost2 = opt.update(g, ost, th)
        th = jnp.where(go, th + upd, th)
        ost = jax.tree.map(lambda a, b: jnp.where(go, a, b), ost2, ost)
        nan = jnp.asarray(jnp.nan, perf.dtype)
        ys = (jnp.where(running, perf, nan), jnp.where(running, mse, nan))
        return (th, ost, k + go.astype(k.dtype), reason), ys

    c0 = (theta0, opt.init(theta0), jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32))
    (th, _, k, reason), (ph, mh) = jax.lax.scan(step, c0, None, length=epochs + 1)
    return unravel(th), ph, mh, k, reason


@eqx.filter_jit
def _fit_batch_jit(x, y, net0, epochs, goal, reg_ratio, min_grad, delta0):
    def one(xb, yb, nb):
        xnorm, ynorm = MapMinMax.fit(xb), MapMinMax.fit(yb)
        net, ph, mh, k, r = _train_one(
            nb,
            xnorm.apply(xb),
            yb,
            ynorm,
            epochs=epochs,
            goal=goal,
            reg_ratio=reg_ratio,
            min_grad=min_grad,
            delta0=delta0,
        )
        return ThesisANN(net, xnorm, ynorm), ph, mh, k, r

    return jax.vmap(one)(x, y, net0)


def fit_thesis_ann_batch(
    x,
    y,
    keys,
    hidden: int = 30,
    epochs: int = 50_000,
    goal: float = 1e-3,
    reg_ratio: float = 0.9,
    min_grad: float = 1e-5,
    delta0: float = 0.07,
    activation: str = "tansig",
):
    """B independent fits in one compiled, vmapped scan over epochs.

    x (B, N, 2) inputs, y (B, N, 2) targets, keys (B,) PRNG keys (one per fit).
    Returns (models, info): ``models`` a :class:`ThesisANN` whose arrays carry a leading
    batch axis B (use :func:`_batched_predict`), ``info`` a dict of numpy arrays:
    ``perf`` (B, epochs+1) and ``mse`` (B, epochs+1) per-epoch histories (NaN after the
    stop), ``n_epochs`` (B,), ``stop_reason`` (B,) (codes in :data:`STOP_REASONS`).
    """
    _ensure_x64()
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}")
    x, y = _f64(x), _f64(y)
    if x.ndim != 3 or y.ndim != 3 or x.shape[:2] != y.shape[:2]:
        raise ValueError(f"x (B,N,D_in) and y (B,N,D_out) expected, got {x.shape}, {y.shape}")
    # goal/ratio/min_grad/delta0 go in as arrays (traced: no recompilation per value);
    # epochs (and the shapes, hidden size and activation carried by net0) fix the program.
    dyn = lambda v: jnp.asarray(float(v), dtype=jnp.float64)
    bits = _key_bits(keys)
    if bits.shape[0] != x.shape[0]:
        raise ValueError(f"need one key per fit: {bits.shape[0]} keys for {x.shape[0]} fits")
    nets = [_init_net(b, x.shape[-1], y.shape[-1], int(hidden), activation) for b in bits]
    net0 = jax.tree.map(lambda *a: jnp.stack(a), *nets)
    models, ph, mh, k, r = _fit_batch_jit(
        x, y, net0, int(epochs), dyn(goal), dyn(reg_ratio), dyn(min_grad), dyn(delta0)
    )
    info = {"perf": np.asarray(ph), "mse": np.asarray(mh), "n_epochs": np.asarray(k), "stop_reason": np.asarray(r)}
    return models, info


def _batched_predict(models: ThesisANN, x) -> jax.Array:
    """models with leading batch B, x (B, M, 2) -> (B, M, 2)."""
    return jax.vmap(lambda m, xb: m(xb))(models, _f64(x))


def fit_thesis_ann(
    x,
    y,
    key: jax.Array,
    hidden: int = 30,
    epochs: int = 50_000,
    goal: float = 1e-3,
    reg_ratio: float = 0.9,
    min_grad: float = 1e-5,
    delta0: float = 0.07,
    activation: str = "tansig",
):
    """``net = train(feedforwardnet(hidden, 'trainrp'), x', y')`` with ``msereg``.

    x (N, 2) inputs, y (N, 2) targets (metres), key a PRNG key.  Returns (model, history):
    the fitted :class:`ThesisANN` and the per-epoch training performance (msereg) as a numpy
    array of shape (n_epochs + 1,) (epoch 0 = initial network), stopping early at
    ``perf <= goal`` (or gradient norm < ``min_grad``) like MATLAB.
    """
    _ensure_x64()
    models, info = fit_thesis_ann_batch(
        _f64(x)[None],
        _f64(y)[None],
        jnp.asarray(key)[None],
        hidden,
        epochs,
        goal,
        reg_ratio,
        min_grad,
        delta0,
        activation,
    )
    model = jax.tree.map(lambda a: a[0], models)
    n = int(info["n_epochs"][0])
    return model, info["perf"][0, : n + 1]


# --------------------------------------------------------------------------- metrics
def error_metrics(est, true) -> dict:
    """2-D position errors of est (N, 2) against true (N, 2): rmse, mean, max (metres) and
    the per-point error norms ``err`` (N,)."""
    d = np.linalg.norm(np.asarray(est, float) - np.asarray(true, float), axis=-1)
    return {"rmse": float(np.sqrt(np.mean(d**2))), "mean": float(np.mean(d)), "max": float(np.max(d)), "err": d}


def thesis_half_sq_errors(true, est) -> dict:
    """The thesis's per-coordinate "error" ½(t − y)² (Tables 5.10-5.16).

    true, est (N, 2).  Returns ``half_sq`` (N, 2) per beacon (x, y) and ``avg`` (2,), the
    average over beacons for x and y.
    """
    e = 0.5 * (np.asarray(true, float) - np.asarray(est, float)) ** 2
    return {"half_sq": e, "avg": e.mean(axis=0)}


def _summ(per_seed: Sequence[dict]) -> dict:
    """list of error_metrics dicts (one per seed) -> {metric: (mean, std)} over seeds."""
    out = {}
    for m in ("rmse", "mean", "max"):
        v = np.array([d[m] for d in per_seed])
        out[m] = (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0)
    out["n_seeds"] = len(per_seed)
    return out


def _row(protocol, inp, target, evaluated_on, per_seed, in_sample, note=""):
    return {
        "protocol": protocol,
        "input": inp,
        "target": target,
        "evaluated_on": evaluated_on,
        "in_sample": in_sample,
        "note": note,
        **_summ(per_seed),
    }


def _se2_fit(src: np.ndarray, dst: np.ndarray):
    """Least-squares rigid SE(2) (Umeyama/Kabsch, no scale) with dst ≈ src @ R.T + t.
    src, dst (N, 2) -> R (2, 2), t (2,)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(0), dst.mean(0)
    h = (src - ms).T @ (dst - md)
    u, _, vt = np.linalg.svd(h)
    s = np.diag([1.0, np.sign(np.linalg.det(vt.T @ u.T)) or 1.0])
    r = vt.T @ s @ u.T
    return r, md - r @ ms


def _affine_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares affine map: dst ≈ [src, 1] @ A.  src, dst (N, 2) -> A (3, 2)."""
    a = np.c_[np.asarray(src, float), np.ones(len(src))]
    return np.linalg.lstsq(a, np.asarray(dst, float), rcond=None)[0]


def _affine_apply(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.c_[np.asarray(x, float), np.ones(len(x))] @ a


def _seed_keys(key, n):
    return jax.random.split(key, n)


# --------------------------------------------------------------------------- protocols
def thesis_protocol(true, slam, key: jax.Array, n_seeds: int = 5, **fit_kw) -> dict:
    """The published protocol and its in-sample inversion, each over ``n_seeds`` fits.

    true (N, 2) surveyed beacons, slam (N, 2) SLAM estimates (same order), key PRNG key.
    (i) thesis: inputs = true, targets = slam, output = net(true), scored against true;
    (ii) inverted (in-sample, optimistic): inputs = slam, targets = true, output =
    net(slam) on the same N beacons.
    Returns ``rows`` (table rows with mean ± std over seeds), ``outputs`` (S, N, 2) and
    ``inverted_outputs`` (S, N, 2), ``metrics``/``inverted_metrics`` per seed,
    ``dev_from_slam`` (S,) RMS distance between the thesis output and the SLAM map,
    ``info``/``inverted_info`` (training histories, see :func:`fit_thesis_ann_batch`).
    """
    true, slam = np.asarray(true, float), np.asarray(slam, float)
    k1, k2 = jax.random.split(key)
    rep = lambda a: np.repeat(a[None], n_seeds, axis=0)
    m1, info1 = fit_thesis_ann_batch(rep(true), rep(slam), _seed_keys(k1, n_seeds), **fit_kw)
    out1 = np.asarray(_batched_predict(m1, rep(true)))
    m2, info2 = fit_thesis_ann_batch(rep(slam), rep(true), _seed_keys(k2, n_seeds), **fit_kw)
    out2 = np.asarray(_batched_predict(m2, rep(slam)))
    met1 = [error_metrics(o, true) for o in out1]
    met2 = [error_metrics(o, true) for o in out2]
    raw = error_metrics(slam, true)
    dev = np.array([error_metrics(o, slam)["rmse"] for o in out1])
    rows = [
        _row("raw SLAM", "-", "-", "all N (no fit)", [raw], False),
        _row(
            "thesis (as published)",
            "true beacons",
            "SLAM",
            "same N (in-sample)",
            met1,
            True,
            "needs the true map as input",
        ),
        _row(
            "inverted thesis",
            "SLAM",
            "true beacons",
            "same N (in-sample)",
            met2,
            True,
            "optimistic: scored on its own training points",
        ),
    ]
    return {
        "rows": rows,
        "outputs": out1,
        "inverted_outputs": out2,
        "metrics": met1,
        "inverted_metrics": met2,
        "raw": raw,
        "dev_from_slam": dev,
        "info": info1,
        "inverted_info": info2,
    }


def loo_protocol(slam, true, key: jax.Array, n_seeds: int = 5, **fit_kw) -> dict:
    """Leave-one-beacon-out: for each beacon i fit on the other N−1 (input SLAM, target
    true), predict beacon i from its SLAM estimate; ``n_seeds`` fits per fold.

    slam, true (N, 2).  The same folds are scored for raw SLAM (no correction), the best
    rigid SE(2) alignment fitted on the N−1 and an affine fit on the N−1 (deterministic);
    an in-sample SE(2) alignment on all N is added for reference.
    Returns ``rows``, ``heldout`` (S, N, 2) network predictions (row i = fold i's
    prediction of beacon i), ``se2_heldout``/``affine_heldout`` (N, 2), per-seed
    ``metrics``, ``info`` (histories, batch index = seed·N + fold).
    """
    slam, true = np.asarray(slam, float), np.asarray(true, float)
    n = len(slam)
    idx = np.array([[j for j in range(n) if j != i] for i in range(n)])  # (N, N-1)
    xs = np.tile(slam[idx], (n_seeds, 1, 1, 1)).reshape(n_seeds * n, n - 1, 2)
    ys = np.tile(true[idx], (n_seeds, 1, 1, 1)).reshape(n_seeds * n, n - 1, 2)
    keys = jax.random.split(key, n_seeds * n)
    models, info = fit_thesis_ann_batch(xs, ys, keys, **fit_kw)
    xq = np.tile(slam[:, None, :], (n_seeds, 1, 1))  # (S·N, 1, 2)
    held = np.asarray(_batched_predict(models, xq)).reshape(n_seeds, n, 2)
    met = [error_metrics(h, true) for h in held]
    se2 = np.empty_like(slam)
    aff = np.empty_like(slam)
    for i in range(n):
        r, t = _se2_fit(slam[idx[i]], true[idx[i]])
        se2[i] = r @ slam[i] + t
        aff[i] = _affine_apply(_affine_fit(slam[idx[i]], true[idx[i]]), slam[i : i + 1])[0]
    r_all, t_all = _se2_fit(slam, true)
    se2_in = slam @ r_all.T + t_all
    raw = error_metrics(slam, true)
    rows = [
        _row("raw SLAM", "-", "-", "each beacon (no fit)", [raw], False),
        _row("LOO ANN", "SLAM", "true beacons", "held-out beacon", met, False),
        _row("LOO SE(2) alignment", "SLAM", "true beacons", "held-out beacon", [error_metrics(se2, true)], False),
        _row("LOO affine", "SLAM", "true beacons", "held-out beacon", [error_metrics(aff, true)], False),
        _row(
            "SE(2) alignment (reference)",
            "SLAM",
            "true beacons",
            "same N (in-sample)",
            [error_metrics(se2_in, true)],
            True,
            "how much of the error is a rigid offset",
        ),
    ]
    return {
        "rows": rows,
        "heldout": held,
        "se2_heldout": se2,
        "affine_heldout": aff,
        "metrics": met,
        "raw": raw,
        "info": info,
    }


def sim_to_real_protocol(sim_pairs, real_slam, real_true, key: jax.Array, n_seeds: int = 5, **fit_kw) -> dict:
    """Train on simulated maps, test on the real beacons.

    sim_pairs: list of (slam (n_k, 2), true (n_k, 2)) from simulator runs (pooled);
    real_slam, real_true (M, 2).  ``n_seeds`` fits (network init) on the pooled pairs; the
    network maps SLAM estimates to positions and is scored on the real beacons it never saw.
    Returns ``rows``, ``outputs`` (S, M, 2), per-seed ``metrics``, ``info``,
    ``n_train`` (pooled training points).
    """
    if len(sim_pairs) == 0:
        raise ValueError("sim_pairs is empty")
    xs = np.concatenate([np.asarray(s, float).reshape(-1, 2) for s, _ in sim_pairs])
    ys = np.concatenate([np.asarray(t, float).reshape(-1, 2) for _, t in sim_pairs])
    real_slam, real_true = np.asarray(real_slam, float), np.asarray(real_true, float)
    rep = lambda a: np.repeat(a[None], n_seeds, axis=0)
    models, info = fit_thesis_ann_batch(rep(xs), rep(ys), _seed_keys(key, n_seeds), **fit_kw)
    out = np.asarray(_batched_predict(models, rep(real_slam)))
    met = [error_metrics(o, real_true) for o in out]
    raw = error_metrics(real_slam, real_true)
    rows = [
        _row("raw SLAM", "-", "-", "real beacons (no fit)", [raw], False),
        _row(
            "sim-to-real ANN",
            "SLAM (simulated)",
            "true (simulated)",
            "real beacons",
            met,
            False,
            f"{len(sim_pairs)} simulated maps, {len(xs)} points",
        ),
    ]
    return {"rows": rows, "outputs": out, "metrics": met, "raw": raw, "info": info, "n_train": int(len(xs))}

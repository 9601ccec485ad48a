"""Typed, frozen configuration dataclasses.

Conventions: lengths in metres, times in seconds, angles in **degrees** in every
field whose name ends in ``_deg`` (and in the angular entries of ``control_std``
and ``pose_std`` as documented); the code converts to radians once.

Range metadata: ``field(metadata={"range": (lo, hi)})`` (inclusive bounds, None =
open), ``{"positive": True}`` for elementwise > 0, ``{"nonneg": True}`` for >= 0,
``{"choices": (...)}`` for enumerations; a class attribute ``ORDERED`` of field pairs
``(lo, hi)`` that must satisfy ``lo < hi``. The loader (``dslam.config.loader``)
validates types and these bounds before any work is done.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Optional


def _f(default, **meta):
    return field(default=default, metadata=meta)


#: Car park ``data.heading_method`` values (``dslam.data.carpark`` checks against these too).
CARPARK_HEADING_METHODS = ("odometry", "fit", "chord")


@dataclass(frozen=True)
class DataConfig:
    """Which dataset to run and how to cut it."""

    spec: str = _f(
        "sim",
        doc="dataset spec relative to DSLAM_DATA: sim, carpark, victoria_park/full, "
        "victoria_park/noassoc, victoria_park/aa3, utias/MRCLAM_DatasetK/RobotN",
    )
    max_time_s: Optional[float] = _f(None, positive=True, doc="use only the first max_time_s seconds of the log")
    initial_heading_deg: Optional[float] = _f(None, doc="car park: initial heading; None = from the GPS track")
    heading_from_gps_s: float = _f(1.0, positive=True, doc="car park: GPS track length used for the heading")
    heading_method: str = _f(
        "odometry",
        choices=CARPARK_HEADING_METHODS,
        doc="car park: initial heading from the GPS track's last fix in the window against "
        "the dead-reckoned one (odometry, the default), from the least-squares rotation "
        "of the dead-reckoned track onto every fix in it (fit), or the plain GPS chord "
        "(chord; biased by the turn and the laser frame's side-slip)",
    )
    pole_radius_m: float = _f(0.0, nonneg=True, doc="car park: add to the beacon range (pole radius correction)")
    min_intensity: int = _f(
        1,
        positive=True,
        doc="car park: laser returns with Intensity >= this are beacon hits (0 would make every return one)",
    )
    laser_time_offset_s: float = _f(
        0.0,
        range=(-1.0, 1.0),
        doc="car park: added to every scan's time stamp (TimeLaser), for a laser "
        "whose stamps lag (or lead) the odometry and GPS clocks; negative = a "
        "scan taken before its stamp (0 = the stamps as logged)",
    )
    camera_time_offset_s: float = _f(
        0.0,
        range=(-1.0, 1.0),
        doc="UTIAS: moves every measurement by this many seconds on the 0.02 s "
        "odometry grid (a multiple of 0.02 s), for camera readings stamped after "
        "they were taken (negative) or before; 0 = the stamps as logged",
    )
    drop_repeats_s: Optional[float] = _f(
        None,
        positive=True,
        doc="UTIAS: drop a measurement that exactly repeats an earlier (barcode, "
        "range, bearing) of the same robot within this many seconds (a stale "
        "camera reading; None = keep them)",
    )
    odom_scale: tuple[float, float] = _f(
        (1.0, 1.0),
        range=(0.05, 20.0),
        doc="UTIAS: multiply the recorded commands (v, omega) by these factors; Victoria Park "
        "(g2o): the odometry increments' (dx, dy) by the first and dtheta by the second. A "
        "synthetic calibration error for tests and studies, or the scale a calibration found "
        "(1, 1 = as logged)",
    )
    odom_shift_s: float = _f(
        0.0,
        range=(-5.0, 5.0),
        doc="UTIAS: move the recorded commands this many seconds later (a multiple of "
        "0.02 s; negative = earlier), a synthetic latency / clock offset for tests and "
        "studies, or the clock offset dslam calibrate estimated (0 = as logged)",
    )


@dataclass(frozen=True)
class SimConfig:
    """Built-in car-park-like simulator (the default dataset)."""

    seed: int = _f(0, nonneg=True)
    duration_s: float = _f(120.0, positive=True)
    speed_mps: float = _f(2.5, positive=True)
    odom_rate_hz: float = _f(40.0, positive=True)
    laser_rate_hz: float = _f(5.0, positive=True)
    range_min_m: float = _f(1.0, nonneg=True)
    range_max_m: float = _f(30.0, positive=True)
    fov_deg: float = _f(180.0, range=(0.0, 360.0))
    # true noise used to corrupt the measurements
    control_std: tuple[float, ...] = _f(
        (0.1, 1.0), nonneg=True, doc="true control noise: ackermann [m/s, deg], unicycle [m/s, deg/s], se2 [m, m, deg]"
    )
    range_std_m: float = _f(0.1, nonneg=True)
    bearing_std_deg: float = _f(1.0, nonneg=True)
    init_std: tuple[float, float, float] = _f(
        (0.0, 0.0, 0.0), nonneg=True, doc="std of the initial pose estimate error [m, m, deg]"
    )
    # systematic errors
    steer_bias_deg: float = _f(0.0, doc="added to the measured steering angle")
    speed_scale_error: float = _f(0.0, range=(-0.9, 10.0), doc="measured speed = true * (1 + this)")
    range_bias_m: float = _f(0.0, doc="added to the measured range")
    # hard association
    clutter_per_frame: float = _f(
        0.0,
        nonneg=True,
        doc="mean (Poisson) number of spurious returns per frame, uniform in range and "
        "field of view, id -1; drawn from their own generator (seed, 1), so the "
        "rest of the run is the same as without",
    )
    twin_beacons_m: Optional[float] = _f(
        None,
        positive=True,
        doc="give every beacon a twin this far away (close landmarks that "
        "nearest neighbour confuses); None = the 15 beacons alone",
    )
    ORDERED: ClassVar[tuple] = (("range_min_m", "range_max_m"),)


@dataclass(frozen=True)
class MotionConfig:
    model: str = _f("ackermann", choices=("ackermann", "unicycle", "se2"))
    wheelbase_m: float = _f(2.83, positive=True, doc="L")
    encoder_offset_m: float = _f(0.76, nonneg=True, doc="H: rear-axle centre to encoder wheel")
    laser_forward_m: float = _f(3.78, doc="a: laser ahead of the rear axle")
    laser_side_m: float = _f(0.50, doc="b: laser beside the rear axle")


@dataclass(frozen=True)
class SensorConfig:
    offset_x_m: float = _f(0.0, doc="sensor position in the pose frame (forward)")
    offset_y_m: float = _f(0.0, doc="sensor position in the pose frame (left)")
    bearing_offset_deg: float = _f(90.0, doc="added to the geometric bearing (car park: +90)")
    range_min_m: float = _f(
        1.0,
        nonneg=True,
        doc="real datasets: observations nearer than this are dropped (the simulator's sensor: sim.range_min_m)",
    )
    range_max_m: float = _f(
        30.0,
        positive=True,
        doc="real datasets: observations farther than this are dropped (car park: the beacon extraction's limit)",
    )
    #: field pairs (lo, hi) that must satisfy lo < hi; the loader checks them on the whole config
    ORDERED: ClassVar[tuple] = (("range_min_m", "range_max_m"),)


@dataclass(frozen=True)
class NoiseConfig:
    """Filter noise (the learnable parameters' initial values)."""

    control_std: tuple[float, ...] = _f(
        (0.7, 7.0), positive=True, doc="ackermann [m/s, deg]; unicycle [m/s, deg/s]; se2 [m, m, deg]"
    )
    pose_std: tuple[float, float, float] = _f(
        (0.0, 0.0, 0.0), nonneg=True, doc="additive pose noise density [m/sqrt(s), m/sqrt(s), deg/sqrt(s)]"
    )
    range_std_m: float = _f(0.10, positive=True)
    bearing_std_deg: float = _f(1.0, positive=True)
    init_std: tuple[float, float, float] = _f((0.1, 0.1, 15.0), nonneg=True, doc="initial pose std [m, m, deg]")
    use_stream_cov: bool = _f(
        True,
        doc="if the data carries per-step covariances, use them (control_std/range/bearing then act as scale factors)",
    )


@dataclass(frozen=True)
class AssocConfig:
    mode: str = _f(
        "nn",
        choices=("known", "nn", "jcbb"),
        doc="data association: known ids, nearest neighbour, or joint compatibility branch and "
        "bound over each frame (jcbb; docs/jcbb.md)",
    )
    gate: float = _f(5.99, positive=True, doc="chi2 gate for an update (2 dof, 95 %)")
    new_gate: float = _f(40.0, positive=True, doc="outside this gate of every landmark: new landmark")
    outlier_gate: Optional[float] = _f(
        None,
        positive=True,
        doc="known mode: reject updates with NIS above this (None = off); with filter.fej "
        "the gate tests the current-estimate NIS, the reported nis is the FEJ one",
    )
    defer_new: Optional[float] = _f(
        None,
        positive=True,
        doc="defer initialising a new landmark (decision 'deferred': the observation "
        "is discarded) while the second-order error of its initialisation at a "
        "2-sigma heading error relative to the map, 2 r sigma^2, exceeds this "
        "many range stds; None = off. Against the misplaced landmarks of a long "
        "blind stretch; a robot that never re-observes a mapped landmark maps "
        "nothing new while it holds",
    )
    gate_inflation_range_m: float = _f(
        0.0,
        nonneg=True,
        doc="nn / jcbb: added (squared) to the range variance of R in the association's chi2 "
        "tests only (gate, new_gate, JCBB's joint test), not the update: a soft floor under S "
        "for gating an overconfident filter; 0 = off; ignored with assoc.mode known",
    )
    gate_inflation_bearing_deg: float = _f(
        0.0, nonneg=True, doc="nn / jcbb: the same for the bearing variance [deg]; 0 = off"
    )
    defer_new_known: bool = _f(
        True,
        doc="assoc.defer_new acts with assoc.mode known too (true); false: only without the "
        "known association (nn, jcbb), so that a config can train with the known association "
        "and defer new landmarks when evaluated without it",
    )
    jcbb_candidates: int = _f(
        4, range=(1, 64), doc="jcbb: individually compatible landmarks kept per observation (those of lowest NIS)"
    )
    jcbb_max_nodes: int = _f(
        2000,
        range=(1, 10_000_000),
        doc="jcbb: most search iterations per frame; a search cut short keeps the best hypothesis found so far",
    )


@dataclass(frozen=True)
class FilterConfig:
    capacity: int = _f(32, range=(1, 4096), doc="N_max landmark slots")
    max_obs: Optional[int] = _f(None, range=(1, 4096), doc="M; None = the largest frame in the data")
    dtype: str = _f("float64", choices=("float32", "float64"))
    chunk: Optional[int] = _f(
        None, range=(1, 1_000_000), doc="checkpointed chunk length for gradients (None = one scan)"
    )
    full_cov: bool = _f(False, doc="store the full joint covariance at every step")
    fej: bool = _f(
        False,
        doc="first-estimates Jacobian EKF (Huang, Mourikis & Roumeliotis): measurement "
        "Jacobians at the frame's propagated pose and each landmark's first estimate, the "
        "motion Jacobian's heading column from successive propagated positions, so that the "
        "linearised filter keeps the true unobservable directions (no spurious heading "
        "information)",
    )
    iterations: int = _f(
        1,
        range=(1, 50),
        doc="linearisations per update: 1 = the EKF, n > 1 = the iterated "
        "EKF (Gauss-Newton on the update's MAP: the measurement is "
        "relinearised n - 1 times at the updated pose and landmark); "
        "not with filter.fej (but see filter.iterate_when)",
    )
    iterate_when: Optional[float] = _f(
        None,
        positive=True,
        doc="iterate (filter.iterations linearisations) only the updates made "
        "while the heading is poorly known against the map: the criterion of "
        "assoc.defer_new, 2 r sigma^2 above this many range stds; the other "
        "updates keep one linearisation (FEJ's with filter.fej). None = "
        "iterate every update (filter.iterations > 1)",
    )


@dataclass(frozen=True)
class RecoverConfig:
    """Divergence detection and recovery inside the scan (:mod:`dslam.filter.recover`; docs/recovery.md).

    Needs assoc.mode = known and an assoc.outlier_gate (it watches what the gate rejects)."""

    enable: bool = _f(
        False,
        doc="detect a lost map (mapped landmarks re-observed but rejected by "
        "assoc.outlier_gate for recover.frames frames in a row) and re-localise "
        "against the map; off = the filter without it (to the bit)",
    )
    frames: int = _f(
        10, range=(1, 100_000), doc="bad frames in a row (no good frame between) that declare the map lost"
    )
    min_rejected: int = _f(
        1,
        range=(1, 4096),
        doc="a frame is bad when at least this many of its sightings of mapped landmarks were rejected ...",
    )
    reject_frac: float = _f(
        1.0, range=(0.0, 1.0), positive=True, doc="... and they are at least this fraction of its sightings (1 = all)"
    )
    pose_std: tuple[float, float, float] = _f(
        (1.0, 1.0, 20.0),
        positive=True,
        doc="the re-localised pose's prior std [m, m, deg] (no correlation with the map)",
    )


@dataclass(frozen=True)
class OutputConfig:
    root: str = _f("results", doc="results root; runs go to <root>/<name>/")
    plots: bool = _f(True)


@dataclass(frozen=True)
class NetConfig:
    """Neural correction inside the filter (issue: learning)."""

    motion: bool = _f(False, doc="learn a control correction from (controls, dt)")
    measurement: bool = _f(False, doc="learn (d range, d bearing) from (range, bearing)")
    hetero: bool = _f(False, doc="learn per-step noise scale factors")
    width: int = _f(32, range=(1, 4096))
    depth: int = _f(2, range=(1, 16))
    learn_noise: bool = _f(True, doc="train the noise parameters")
    affine: str = _f(
        "both",
        choices=("both", "gain", "offset", "physical"),
        doc="explicit affine control terms: a gain and an offset on every control (both), only "
        "gains, only offsets, or physical: a gain on the linear controls (speed scale error) "
        "and an offset on the angular ones (steering / turn-rate bias); at a constant speed a "
        "speed gain and a speed offset are indistinguishable",
    )
    residual: bool = _f(
        True,
        doc="an MLP residual on top of the affine motion / measurement terms "
        "(off: affine only, e.g. to identify a bias and a scale error)",
    )
    clip_inputs: bool = _f(
        False,
        doc="clip every MLP's inputs (controls, dt, range, bearing) to the range they had "
        "in the training data, so that a net does not extrapolate beyond what it "
        "was fitted on (the box is stored in the checkpoint). Off by default, so "
        "that a config or run folder written before this key reads as it ran",
    )
    lag: bool = _f(False, doc="learn a first-order lag on the controls (u_eff += a (u - u_eff), a = dt/(tau+dt))")
    lag_init_s: float = _f(0.1, positive=True, doc="initial lag time constant tau [s] (net.lag only)")
    range_bearing: int = _f(
        0,
        range=(0, 8),
        doc="degree of a learned range scale polynomial in the bearing, range' = range (1 + "
        "sum_k a_k (bearing / b_in)^k), k = 1..degree (a camera whose range error grows "
        "towards the image edge); 0 = off",
    )


@dataclass(frozen=True)
class LossConfig:
    pose: float = _f(1.0, nonneg=True)
    heading: float = _f(0.0, nonneg=True)
    landmark: float = _f(0.0, nonneg=True)
    nll: float = _f(0.0, nonneg=True)
    innovation_nll: float = _f(0.0, nonneg=True)
    innovation_outlier_nll: Optional[float] = _f(
        None,
        positive=True,
        doc="robust innovation_nll term: the NLL C0 of an outlier (a contaminated Gaussian: "
        "each update -log(exp(-nll) + exp(-C0)), an unused observation of a mapped landmark "
        "C0; docs/victoria_park.md, Rule 2); None = the plain Gaussian NLL per update",
    )


@dataclass(frozen=True)
class TrainConfig:
    seed: int = _f(0, nonneg=True)
    epochs: int = _f(50, range=(1, 1_000_000))
    lr: float = _f(1e-2, positive=True)
    lr_schedule: str = _f("cosine", choices=("constant", "cosine", "exponential"))
    lr_decay: float = _f(0.1, positive=True)
    warmup_steps: int = _f(0, nonneg=True)
    clip_norm: float = _f(1.0, positive=True)
    window: int = _f(2000, range=(2, 10_000_000))
    carry_state: bool = _f(True, doc="carry the filter state across windows (else re-initialise)")
    batch_size: int = _f(4, range=(1, 4096))
    patience: int = _f(10, range=(1, 1_000_000))
    train_data: tuple[str, ...] = _f((), doc="dataset specs to train on (default: data.spec)")
    val_data: tuple[str, ...] = _f((), doc="dataset specs for validation / early stopping")
    val_windows: bool = _f(
        False,
        doc="validate the val_data sequences in windows of train.window steps, each "
        "re-initialised at the truth like the training windows (carry_state "
        "false), instead of one whole run from the start: the loss then "
        "measures the model over minutes, not one run's accumulated global "
        "heading error (the train sequences' val_fraction tails stay whole)",
    )
    train_fraction: float = _f(1.0, range=(0.0, 1.0), doc="train on the first fraction of each sequence")
    val_fraction: float = _f(
        0.0, range=(0.0, 1.0), doc="validate on the last fraction of each train sequence (before the test_fraction)"
    )
    test_fraction: float = _f(
        0.0,
        range=(0.0, 1.0),
        doc="hold out the last fraction of each train sequence from training AND validation (the held-out test part)",
    )
    ema_decay: float = _f(
        0.0,
        range=(0.0, 0.9999),
        doc="validate, early-stop on and keep (checkpoint.eqx) an exponential moving average of "
        "the parameters over optimiser steps, ema <- d * ema + (1 - d) * params, "
        "started at the initial parameters; 0 = off (the raw parameters). Training "
        "itself follows the raw parameters",
    )
    freeze_association: bool = _f(
        False,
        doc="nearest-neighbour data: train with the associations fixed to "
        "those the untrained filter makes on the training data (a "
        "smooth loss; evaluation still uses nearest neighbour, and "
        "on the car park such models lost validation by far under "
        "it: results/studies/carpark_freeze_select/carpark_freeze_select.md)",
    )
    group: bool = _f(
        True,
        doc="regroup windows into (predictions..., frame) groups (dslam.filter.groups): "
        "identical results, fewer full-covariance scan steps",
    )
    init_checkpoint: Optional[str] = _f(
        None,
        doc="start from the learned parameters (noise, correction) of "
        "this checkpoint instead of the zero-initialised net; its "
        "net.* structure must equal this config's (fine-tuning, "
        "e.g. unsupervised adaptation with loss.innovation_nll)",
    )
    freeze: tuple[str, ...] = _f(
        (),
        choices=("noise", "motion", "measurement", "hetero"),
        doc="parameter groups kept fixed while training (with init_checkpoint: "
        "adapt only the rest): noise = the noise parameters, motion = the "
        "control correction (gains, offsets, lag, residual), measurement = "
        "the range / bearing correction, hetero = the noise-scale nets",
    )


@dataclass(frozen=True)
class Config:
    """The whole run configuration."""

    name: str = _f("sim", doc="run name: results go to <output.root>/<name>/")
    data: DataConfig = field(default_factory=DataConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    assoc: AssocConfig = field(default_factory=AssocConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    net: NetConfig = field(default_factory=NetConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    recover: RecoverConfig = field(default_factory=RecoverConfig)

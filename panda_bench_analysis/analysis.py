"""Per-run and per-suite metrics of recorded runs (docs/reference.md, Metrics), from :mod:`.bag` data and
:mod:`.metrics`.

A run is cut into **goal segments** at the reference's segment starts
(:meth:`Trajectory.segment_starts`: the first point and the start of every
motion); a segment lasts until the next one starts (the last until the data
end) and its **target** is the reference position at its last sample. Per
segment, in joint space and at the end effector (forward kinematics of the
run's URDF, :class:`panda_bench_sim.kinematics.Kinematics`):

* tracking error ``e = q_d(t) − q(t)`` (the moving reference) → IAE, ISE, ITAE, RMSE;
* error to the target ``e_f = q_target − q(t)`` → time to reach (all joints in
  the absolute band, held to the segment end), steady-state error;
* the response ``q(t)`` from the measured start to the target → rise time,
  relative (2 %) settling time, overshoot, for joints that move at least
  ``min_step_rad``.

Jitter, saturation and energy use the applied torque over the whole run.
Each push (:class:`~.bag.Disturbance`) is judged on the deviation from the
**undisturbed behaviour**: the same controller's run of the same reference on
the same plant without pushes when the results hold one (lockstep runs are
deterministic, so the difference is exactly the push's effect), else the
reference itself. Every parameter comes from ``config/analysis.yaml`` and is
written into the results.
"""
from __future__ import annotations

import hashlib
import math
import pickle
import warnings
from concurrent.futures import Executor
from dataclasses import asdict, dataclass, field, fields
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from panda_bench_sim.contract.config import ConfigError, as_float, as_str, check_keys, data_dir, load_yaml, parse_yaml
from panda_bench_sim.contract.panda import JOINT_NAMES, N_JOINTS, TAU_MAX
from panda_bench_sim.core import PandaModel, load_preset
from panda_bench_sim.kinematics import Kinematics

from . import metrics as m
from . import stats
from .admissibility import first_violations, load_limits, verdict
from .bag import Disturbance, Results, RunData, SkippedBag, results_folder, run_name, try_load_bag
from .workers import job_pool, report_workers

__all__ = ["NEGATIVE_CONTROLS", "RECOVERY_FRACTIONS", "AnalysisParameters", "load_parameters", "Segment",
           "RunAnalysis", "SuiteAnalysis", "goal_segments", "analyze_run", "analyze_results", "find_baseline",
           "UNITS", "SUMMARY_METRICS", "PUSH_METRICS", "DEFINITIONS", "PAPER_LABELS", "scenario_data", "analyze_folder",
           "reanalyze", "report_workers", "report_pool", "release_memory", "controller_order"]

DEFAULT_PARAMETERS = "analysis.yaml"

# Paper's names of our controllers (docs/reference.md, Paper numbers).
PAPER_LABELS = {
    "joint_effort_controller": "effort",
    "joint_position_controller": "position",
    "joint_velocity_controller": "velocity",
    "aic": "AIC",
    "mrac": "MRAC",
    # beyond the paper: the model-based baselines and the negative control
    "computed_torque_controller": "computed torque",
    "joint_impedance_controller": "joint impedance",
    "joint_effort_controller.open_loop": "effort open loop",
}
# Controllers shown as negative controls: expected to fail, never compared as "the" controller.
NEGATIVE_CONTROLS = ("joint_effort_controller.open_loop",)


# ---------------------------------------------------------------------------------- parameters
_ANALYSIS_KEYS = {"rise_low": float, "rise_high": float, "min_step_rad": float, "ee_link": str, "figure_dpi": float}


@dataclass(frozen=True)
class AnalysisParameters:
    """The metric parameters (:class:`metrics.MetricParameters`) plus how the analysis applies them."""

    metrics: m.MetricParameters
    rise_low: float
    rise_high: float
    min_step_rad: float
    ee_link: str
    figure_dpi: float
    source: str = ""
    statistics: stats.BootstrapSettings = stats.DEFAULT  # intervals over repeated runs (section "statistics")

    def as_dict(self) -> dict:
        out = self.metrics.as_dict()
        out.update(rise_low=self.rise_low, rise_high=self.rise_high, min_step_rad=self.min_step_rad,
                   ee_link=self.ee_link, figure_dpi=self.figure_dpi)
        out.update({f"statistics.{k}": v for k, v in self.statistics.as_dict().items()})
        return out


def _section(data: dict, key: str, source) -> dict:
    value = data.get(key, {})
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(source, key, "expected a mapping")
    return value


_STATISTICS_KEYS = {"confidence", "resamples", "seed"}


def _read_parameter_file(path: Path) -> tuple[dict, dict, dict]:
    data = load_yaml(path)
    check_keys(data, {"metrics", "analysis", "statistics"}, path)
    metric_fields = {f.name: f for f in fields(m.MetricParameters)}
    mp = _section(data, "metrics", path)
    check_keys(mp, metric_fields, path, "metrics.")
    values = {}
    for k, v in mp.items():
        if metric_fields[k].type in ("int", int):
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise ConfigError(path, f"metrics.{k}", f"expected an integer >= 2, got {v!r}")
            values[k] = v
        else:
            values[k] = as_float(v, path, f"metrics.{k}", min_value=0.0)
    ap = _section(data, "analysis", path)
    check_keys(ap, _ANALYSIS_KEYS, path, "analysis.")
    avalues = {}
    for k, v in ap.items():
        if _ANALYSIS_KEYS[k] is str:
            avalues[k] = as_str(v, path, f"analysis.{k}")
        else:
            avalues[k] = as_float(v, path, f"analysis.{k}", min_value=0.0)
    sp = _section(data, "statistics", path)
    check_keys(sp, _STATISTICS_KEYS, path, "statistics.")
    svalues = {}
    for k, v in sp.items():
        if k == "confidence":
            svalues[k] = as_float(v, path, "statistics.confidence", min_value=0.0, exclusive_min=True, max_value=0.999)
        elif isinstance(v, bool) or not isinstance(v, int) or v < (100 if k == "resamples" else 0):
            raise ConfigError(path, f"statistics.{k}", f"expected an integer >= {100 if k == 'resamples' else 0}, "
                                                      f"got {v!r}")
        else:
            svalues[k] = v
    return values, avalues, svalues


def load_parameters(path=None) -> AnalysisParameters:
    """Parameters from ``config/analysis.yaml``, overlaid with ``path`` (a YAML file) when given.

    Unknown keys and bad values raise :class:`ConfigError` naming file and key.
    """
    default = data_dir("config") / DEFAULT_PARAMETERS
    mv, av, sv = _read_parameter_file(default)
    metric_names = {f.name for f in fields(m.MetricParameters)}
    missing = sorted((metric_names - set(mv)) | (set(_ANALYSIS_KEYS) - set(av)))
    if missing:
        raise ConfigError(default, missing[0], "missing (the shipped defaults must list every parameter)")
    source = str(default)
    if path is not None:
        umv, uav, usv = _read_parameter_file(Path(path))
        mv.update(umv)
        av.update(uav)
        sv.update(usv)
        source = f"{path} (over {default})"
    if not 0.0 <= av["rise_low"] < av["rise_high"] <= 1.0:
        raise ConfigError(source, "analysis.rise_low", "need 0 <= rise_low < rise_high <= 1")
    return AnalysisParameters(metrics=m.MetricParameters(**mv), source=source,
                              statistics=stats.BootstrapSettings(**sv), **av)


# ---------------------------------------------------------------------------------- units and definitions
UNITS = {
    "time_to_reach_s": "s", "rise_time_s": "s", "settling_time_rel_s": "s", "overshoot_pct": "%",
    "steady_state_error_rad": "rad", "iae_rad_s": "rad·s", "ise_rad2_s": "rad²·s", "itae_rad_s2": "rad·s²",
    "rmse_rad": "rad", "step_rad": "rad", "max_abs_error_rad": "rad",
    "steady_state_error_m": "m", "rmse_m": "m", "iae_m_s": "m·s", "step_m": "m", "max_error_m": "m",
    "tv_rate_Nm_s": "N·m/s", "rms_rate_Nm_s": "N·m/s", "hf_ratio": "1", "dominant_hz": "Hz",
    "saturation_ratio": "1", "effort_energy_N2m2s": "N²·m²·s", "work_J": "J",
    "peak_deviation_rad": "rad", "recovery_time_s": "s", "response_time_s": "s", "peak_deviation_m": "m",
    "recovered": "bool", "cycle_time_s": "s",
    "time_to_reach_after_reference_s": "s", "hp_rms_Nm": "N·m", "hp_tv_rate_Nm_s": "N·m/s",
    "gravity_free_energy_N2m2s": "N²·m²·s", "recovery_50_s": "s", "recovery_90_s": "s",
}
# Fractions of the peak push deviation whose recovery is timed (band-independent robustness).
RECOVERY_FRACTIONS = (0.5, 0.9)

#: The scalar per-run metrics of a run's ``summary`` (name → unit): what a tuning objective may weight.
#: Means are over moves (or pushes); maxima are the worst segment (or push); NaN where undefined
#: (e.g. time_to_reach_max_s when a move never reached its target, push metrics without pushes).
SUMMARY_METRICS = {
    "moves_reached": "1", "time_to_reach_mean_s": "s", "time_to_reach_max_s": "s", "ee_time_to_reach_mean_s": "s",
    "time_to_reach_charged_mean_s": "s",
    "rise_time_mean_s": "s", "settling_time_rel_mean_s": "s", "overshoot_max_pct": "%",
    "steady_state_error_max_rad": "rad", "ee_steady_state_error_max_m": "m", "rmse_rad": "rad", "ee_rmse_m": "m",
    "iae_rad_s": "rad·s", "itae_rad_s2": "rad·s²", "ise_rad2_s": "rad²·s", "cycle_time_s": "s",
    "tv_rate_Nm_s": "N·m/s", "hf_ratio": "1", "dominant_hz": "Hz", "rms_rate_Nm_s": "N·m/s",
    "saturation_ratio": "1", "effort_energy_N2m2s": "N²·m²·s", "work_J": "J", "pushes_recovered": "1",
    "recovery_time_mean_s": "s", "response_time_mean_s": "s", "peak_deviation_max_rad": "rad",
    "ee_peak_deviation_max_m": "m",
    "time_to_reach_after_reference_mean_s": "s", "hp_rms_Nm": "N·m", "hp_tv_rate_Nm_s": "N·m/s",
    "transient_hp_rms_Nm": "N·m",
    "gravity_free_energy_N2m2s": "N²·m²·s", "deviation_iae_mean_rad_s": "rad·s", "recovery_50_mean_s": "s",
    "recovery_90_mean_s": "s", "push_tv_excess_mean_Nm_s": "N·m/s",
}

# Summary metrics defined over a run's pushes: a run without pushes has none of them (NaN), and that is not a
# failure of the run (the tuner's cost leaves them out of such a run, panda_bench_tasks.tuning.run_cost).
PUSH_METRICS = ("recovery_time_mean_s", "response_time_mean_s", "peak_deviation_max_rad", "ee_peak_deviation_max_m",
                "deviation_iae_mean_rad_s", "recovery_50_mean_s", "recovery_90_mean_s", "push_tv_excess_mean_Nm_s")

DEFINITIONS = [
    ("goal segment", "from one reference segment start (first point, start of each motion) to the next; target "
     "q_target = reference position at the segment's last sample; a 'move' when the measured start is outside "
     "abs_band_rad of the target, else a 'hold'"),
    ("time to reach", "time from the segment start until max over joints |q_target − q| ≤ abs_band_rad and stays "
     "there until the segment ends (first sample after the last violation); per joint the same with that joint "
     "alone (= absolute-band settling time); end effector: ‖FK(q_target) − FK(q)‖ ≤ ee_band_m"),
    ("time to reach, misses charged", "the mean time to reach over every move, a move that never reached its "
     "target counted as its whole segment length (the plain mean is over reached moves only; the moves reached "
     "stand beside it)"),
    ("time to reach after the reference", "the lag behind the reference: time from the reference's arrival at "
     "the target (the end of a quintic move; the goal switch itself for a step schedule) until max over joints "
     "|q_target − q| ≤ abs_band_rad and stays there until the segment ends; 0 when within the band by then. "
     "On step tasks it equals the time to reach; on quintic tasks it measures the controller, not the move time"),
    ("rise time", "time for q to go from rise_low to rise_high of the step q_target − q(start), first crossings, "
     "linear interpolation; joints with |step| ≥ min_step_rad; segment value = slowest joint"),
    ("settling time (relative)", "time from the segment start until |q − q_target| ≤ rel_band·|step| holds to the "
     "segment end; joints with |step| ≥ min_step_rad; segment value = slowest joint"),
    ("overshoot", "100·max(0, (peak − q_target)·sign(step)/|step|) in the step direction; segment value = max"),
    ("steady-state error", "mean |q_target − q| over the last steady_window_s of the segment; segment value = "
     "worst joint; end effector: mean ‖FK(q_target) − FK(q)‖"),
    ("IAE / ISE / ITAE", "∫|e|dt, ∫e²dt, ∫(t − t_start)|e|dt of the tracking error e = q_d(t) − q(t) over the "
     "segment (trapezoid rule); segment value = sum over joints"),
    ("RMSE", "sqrt(mean e²) over the samples; all joints = RMS over joints and samples; end effector: RMS of "
     "‖FK(q_d) − FK(q)‖"),
    ("jitter: total variation rate", "Σ|τ_{k+1} − τ_k| / duration of the applied torque at the full control rate; "
     "all joints = sum"),
    ("jitter: RMS of τ̇", "sqrt(mean ((τ_{k+1} − τ_k)/Δt)²); all joints = worst joint"),
    ("jitter: high-pass RMS (the chatter; primary)", "RMS of the applied torque after a zero-phase Butterworth "
     "high-pass (highpass_order, cut-off hf_cutoff_hz, scipy.signal.sosfiltfilt over the whole run), N·m, over "
     "the steady samples only: outside the first startup_s, the transient_s after each move's start and each push "
     "until transient_s after its end. Absolute, so a controller is not ranked by its own total power; all "
     "joints = worst joint (named)"),
    ("jitter: transient high-pass RMS", "the same RMS over the windows the chatter leaves out (start-up, move "
     "starts, pushes): the jumps a controller makes there, reported apart"),
    ("jitter: high-frequency share", "Σ hp² / Σ τ² over the steady samples (time domain, τ not detrended, so the "
     "torque that moves and holds the arm stays in the denominator); all joints = worst joint"),
    ("jitter: high-pass total variation", "Σ|hp_{k+1} − hp_k| over consecutive steady samples / their duration; "
     "all joints = sum"),
    ("jitter: dominant frequency", "largest Welch PSD peak at or above hf_cutoff_hz (parabolic refinement): the "
     "chatter's frequency, not the motion's; reported for the joint with the highest high-pass RMS"),
    ("saturation ratio", "fraction of samples with |τ| ≥ τ_max − saturation_tol (τ_max = 87/12 N·m); all joints = "
     "worst joint"),
    ("energy", "∫τ²dt (effort energy) and ∫|τ q̇|dt (mechanical work) of the applied torque; all joints = sum"),
    ("energy above gravity", "∫(τ − g(q))²dt with g(q) the gravity torque of the measured pose from the plant "
     "preset's model, so holding the arm up does not dominate; all joints = sum"),
    ("push deviation", "d(t) = q_base(t) − q(t), with q_base the run's undisturbed twin (the same controller, "
     "gains, plant, scenario and seed with the pushes off, run beside it: panda-bench run, suite and study do; "
     "--no-twin skips it), else q_d(t) — then the deviation holds the controller's own tracking lag; end "
     "effector: ‖FK(q_base) − FK(q)‖"),
    ("push torque excess", "total variation rate of the applied torque from push onset to the window's end "
     "minus the twin's over the same samples: what the push added, not the noise floor; all joints = sum; "
     "— without a twin"),
    ("peak deviation", "max |d| from push onset to the end of the recovery window (push end + recovery_timeout_s, "
     "cut at the next push; with the reference as baseline also at the next goal segment)"),
    ("recovery time", "time from the push's end until every joint's |d| ≤ recovery_band_rad holds to the end of "
     "the window; not recovered (—) when the last sample of the window is outside"),
    ("response time", "the paper's Table 1/2 column: push duration + recovery time, i.e. from the onset of the "
     "force until the arm is back"),
    ("disturbance IAE (deviation IAE)", "∫|d|dt over the window; all joints = sum"),
    ("recovery of 50 % / 90 % of the peak", "time from the push's end until max over joints |d| ≤ 0.5 (0.1) × "
     "its peak in the window and stays there to the window's end: scales with the push's own effect, so it "
     "does not depend on where a fixed band sits"),
    ("cycle time", "time from the first sample until the last goal segment's target is reached"),
]


# ---------------------------------------------------------------------------------- helpers
def _quiet(fn, *args, **kw):
    """Call ``fn`` with numpy's all-NaN / empty-slice warnings silenced (NaN results are meaningful)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(*args, **kw)


def _nanmax(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(_quiet(np.nanmax, x)) if x.size and np.isfinite(x).any() else math.nan


def _nanmean(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(_quiet(np.nanmean, x)) if x.size and np.isfinite(x).any() else math.nan


def _strict_max(x) -> float:
    """max, NaN if any entry is NaN (a joint that never settles makes the segment unsettled), NaN if empty."""
    x = np.asarray(x, dtype=float)
    return float(np.max(x)) if x.size else math.nan


def _per_joint(values) -> dict:
    v = np.asarray(values, dtype=float).reshape(-1)
    return {name: float(v[i]) for i, name in enumerate(JOINT_NAMES)}


def _worst_joint(values) -> str | None:
    v = np.asarray(values, dtype=float)
    if not np.isfinite(v).any():
        return None
    return JOINT_NAMES[int(_quiet(np.nanargmax, v))]


@lru_cache(maxsize=8)
def run_kinematics(urdf: str):
    return Kinematics.from_urdf(urdf)


#: The last reference positions' forward kinematics: [(urdf, link, q_ref, positions)], most recent first.
_REFERENCE_FK: list[tuple[str, str, np.ndarray, np.ndarray]] = []


def reference_positions(urdf: str, q_ref: np.ndarray, link: str) -> np.ndarray:
    """``run_kinematics(urdf).positions_many(q_ref, link)``, computed once for equal reference positions: the
    runs of a study share their reference sample for sample (one schedule, one stamp clock), so a worker's
    later runs take a copy of the first one's (the same function of the same numbers, the same bits)."""
    for k, (u, lk, q, pos) in enumerate(_REFERENCE_FK):
        if u == urdf and lk == link and q.shape == q_ref.shape and np.array_equal(q, q_ref):
            _REFERENCE_FK.insert(0, _REFERENCE_FK.pop(k))
            return pos.copy()
    pos = run_kinematics(urdf).positions_many(q_ref, link)
    _REFERENCE_FK.insert(0, (urdf, link, np.array(q_ref, dtype=float), pos.copy()))
    del _REFERENCE_FK[2:]
    return pos


def run_urdf(run: RunData) -> tuple[str, str | None]:
    """The URDF for a run's forward kinematics and a warning when the recorded one is not available here."""
    plant = run.config.get("plant") if isinstance(run.config.get("plant"), dict) else {}
    recorded = plant.get("urdf")
    urdf_dir = data_dir("urdf")
    if recorded:
        p = Path(recorded)
        if p.is_file():
            return str(p), None
        if (urdf_dir / p.name).is_file():
            return str(urdf_dir / p.name), None
        return str(urdf_dir / "panda.urdf"), (f"recorded URDF {recorded} not found; end-effector metrics use "
                                              f"{urdf_dir / 'panda.urdf'} (same kinematics)")
    return str(urdf_dir / "panda.urdf"), None


# ---------------------------------------------------------------------------------- segments
@dataclass(frozen=True)
class Segment:
    index: int
    t_start: float
    t_end: float          # exclusive (the next segment's start), or the last sample's time for the last segment
    i0: int               # sample slice [i0, i1)
    i1: int
    kind: str             # "move" or "hold"
    pose: str | None      # from the task's segment_start event, when one matches
    target: np.ndarray


def goal_segments(run: RunData, params: AnalysisParameters) -> list[Segment]:
    """The run's goal segments (see module docstring), labelled from matching ``segment_start`` events."""
    t = run.t
    starts = run.reference.segment_starts()
    starts = starts[(starts <= t[-1])]
    if starts.size == 0 or starts[0] > t[0]:
        starts = np.concatenate(([t[0]], starts))  # before the reference's first point it holds that point
    # Point times are (stamp + time_from_start) ns · 1e-9: allow the sub-ns rounding when locating them.
    idx = np.searchsorted(t, starts - 0.5e-9, side="left")
    # Two starts within one sample collapse into one segment.
    keep = np.concatenate(([True], np.diff(idx) > 0))
    starts, idx = starts[keep], idx[keep]
    bounds = np.concatenate((idx, [t.size]))
    tol = max(run.control_period, 1e-6) * 1.01
    labels = run.events_named("segment_start")
    out = []
    for k in range(starts.size):
        i0, i1 = int(bounds[k]), int(bounds[k + 1])
        if i1 - i0 < 2:
            continue
        target = run.q_ref[i1 - 1].copy()
        moving = bool(np.max(np.abs(target - run.q[i0])) > params.metrics.abs_band_rad)
        pose = None
        for e in labels:
            if abs(int(e.get("stamp_ns", 0)) * 1e-9 - starts[k]) <= tol:
                pose = e.get("pose")
                break
        t_end = float(starts[k + 1]) if k + 1 < starts.size else float(t[-1])
        out.append(Segment(len(out), float(t[i0]), t_end, i0, i1, "move" if moving else "hold",
                           None if pose is None else str(pose), target))
    return out


# ---------------------------------------------------------------------------------- run analysis
@dataclass(eq=False)
class RunAnalysis:
    """One run's metrics (``metrics``: JSON-ready) and the derived signals the figures need."""

    run: RunData
    metrics: dict
    segments: list[Segment]
    ee: np.ndarray            # (N, 3) end-effector position, m
    ee_ref: np.ndarray        # (N, 3) FK of the reference
    baseline_q: np.ndarray    # (N, 7) undisturbed behaviour for the push deviation
    baseline_ee: np.ndarray
    baseline_name: str        # "reference" or the undisturbed run's name
    windows: list[tuple[float, float]] = field(default_factory=list)  # push evaluation windows
    baseline_path: Path | None = None  # the undisturbed run's bag (None: the reference)
    saved: Path | None = None  # the whole analysis, pickled by its job for the run's figures (saved_analysis)

    @property
    def name(self) -> str:
        return self.run.name

    def without_samples(self) -> "RunAnalysis":
        """The metrics without the per-tick signals (this run's and its baseline's arrays): what the tables and
        statistics read. ``run.lean`` is True; :func:`reanalyze` gives the whole analysis back from the bags."""
        empty = np.zeros((0, 3))
        return RunAnalysis(self.run.without_samples(), self.metrics, self.segments, empty, empty,
                           np.zeros((0, N_JOINTS)), empty, self.baseline_name, self.windows, self.baseline_path)


def _segment_metrics(run: RunData, seg: Segment, ee: np.ndarray, ee_ref: np.ndarray, fk_target: np.ndarray,
                     p: AnalysisParameters) -> dict:
    mp = p.metrics
    sl = slice(seg.i0, seg.i1)
    t = run.t[sl]
    q = run.q[sl]
    e = run.q_ref[sl] - q
    e_f = seg.target - q
    q0 = q[0]
    step = seg.target - q0
    eligible = np.abs(step) >= p.min_step_rad

    ttr_j = m.time_to_reach(t, e_f, mp.abs_band_rad, seg.t_start)
    t_arrive = _reference_arrival(run, seg)
    rise = np.where(eligible, m.rise_time(t, q, q0, seg.target, p.rise_low, p.rise_high), np.nan)
    settle = np.where(eligible, m.settling_time_relative(t, q, q0, seg.target, mp.rel_band, seg.t_start), np.nan)
    over = np.where(eligible, m.overshoot_percent(q, q0, seg.target), np.nan)
    sse = m.steady_state_error(t, e_f, mp.steady_window_s)
    iae = m.iae(t, e)
    ise = m.ise(t, e)
    itae = m.itae(t, e, seg.t_start)
    rmse = m.rmse(e)

    ee_seg = ee[sl]
    ee_err = np.linalg.norm(ee_ref[sl] - ee_seg, axis=1)
    ee_err_f = np.linalg.norm(fk_target - ee_seg, axis=1)
    return {
        "index": seg.index, "kind": seg.kind, "pose": seg.pose, "t_start": seg.t_start, "t_end": seg.t_end,
        "target_rad": _per_joint(seg.target),
        "joint": {
            "step_rad": _per_joint(step), "time_to_reach_s": _per_joint(ttr_j), "rise_time_s": _per_joint(rise),
            "settling_time_rel_s": _per_joint(settle), "overshoot_pct": _per_joint(over),
            "steady_state_error_rad": _per_joint(sse), "iae_rad_s": _per_joint(iae), "ise_rad2_s": _per_joint(ise),
            "itae_rad_s2": _per_joint(itae), "rmse_rad": _per_joint(rmse),
        },
        "all": {
            "step_rad": float(np.max(np.abs(step))),
            "time_to_reach_s": m.time_to_reach_all(t, e_f, mp.abs_band_rad, seg.t_start),
            "reference_arrival_s": t_arrive,
            "time_to_reach_after_reference_s": m.time_to_reach_all(t, e_f, mp.abs_band_rad, t_arrive),
            "rise_time_s": _strict_max(rise[eligible]),
            "settling_time_rel_s": _strict_max(settle[eligible]),
            "overshoot_pct": _strict_max(over[eligible]),
            "steady_state_error_rad": float(np.max(sse)),
            "iae_rad_s": float(np.sum(iae)), "ise_rad2_s": float(np.sum(ise)), "itae_rad_s2": float(np.sum(itae)),
            "rmse_rad": float(np.sqrt(np.mean(rmse ** 2))),
        },
        "ee": {
            "step_m": float(ee_err_f[0]),
            "time_to_reach_s": m.time_to_reach(t, ee_err_f, mp.ee_band_m, seg.t_start),
            "steady_state_error_m": m.steady_state_error(t, ee_err_f, mp.steady_window_s),
            "rmse_m": m.rmse(ee_err), "iae_m_s": m.iae(t, ee_err),
        },
    }


def _reference_arrival(run: RunData, seg: Segment) -> float:
    """When the reference arrives at the segment's target: a step schedule's goal switch (its segment start,
    positions-only reference), a smooth reference's first sample from which it holds the target exactly."""
    if not run.reference.has_velocities:
        return seg.t_start
    at = np.all(run.q_ref[seg.i0:seg.i1] == seg.target, axis=1)
    off = np.flatnonzero(~at)
    k = 0 if off.size == 0 else int(off[-1]) + 1
    return float(run.t[seg.i0 + min(k, seg.i1 - seg.i0 - 1)])


def _transient_windows(run: RunData, segments: list[Segment], p: AnalysisParameters) -> list[tuple[float, float]]:
    """Where the torque is expected to jump, not chatter: the start-up, each move's start, each push until
    transient_s after it ends."""
    mp = p.metrics
    t0 = float(run.t[0])
    out = [(t0, t0 + mp.startup_s)]
    out += [(s.t_start, s.t_start + mp.transient_s) for s in segments if s.kind == "move"]
    out += [(d.t_on, (d.t_off if d.t_off is not None else float(run.t[-1])) + mp.transient_s)
            for d in run.disturbances]
    return out


def _jitter_metrics(run: RunData, segments: list[Segment], p: AnalysisParameters) -> dict:
    """Jitter of the applied torque. The chatter measures (high-pass RMS, its share, its total variation)
    are taken over the steady samples only, outside :func:`_transient_windows`; the high-pass RMS over those
    windows is reported as ``transient_hp_rms_Nm``. Total variation, RMS of τ̇ and saturation cover the run."""
    mp = p.metrics
    t, tau = run.t, run.tau
    tv = m.total_variation_rate(t, tau)
    rr = m.rms_rate(t, tau)
    sat = m.saturation_ratio(tau, TAU_MAX, mp.saturation_tol)
    hp = np.asarray(m.highpass(t, tau, mp.hf_cutoff_hz, mp.highpass_order))  # on the whole run, then masked
    transient = m.windows_mask(t, _transient_windows(run, segments, p))
    steady = ~transient
    nan = np.full(N_JOINTS, np.nan)
    hp_rms = np.sqrt(np.mean(hp[steady] ** 2, axis=0)) if steady.any() else nan
    hp_rms_transient = np.sqrt(np.mean(hp[transient] ** 2, axis=0)) if transient.any() else nan
    share = m.highpass_share(tau, hp, steady) if steady.any() else nan
    # total variation of the chatter per second of steady time: the jumps across a window's edge left out
    step = np.abs(np.diff(hp, axis=0))[steady[1:] & steady[:-1]]
    steady_s = step.shape[0] * run.control_period if step.size else 0.0
    hp_tv = step.sum(axis=0) / steady_s if steady_s > 0 else nan
    dom = m.dominant_frequency(t, tau, mp.hf_cutoff_hz, mp.welch_nperseg)  # the chatter's, not the motion's
    worst = _worst_joint(hp_rms)
    return {
        "joint": {"tv_rate_Nm_s": _per_joint(tv), "rms_rate_Nm_s": _per_joint(rr), "hf_ratio": _per_joint(share),
                  "dominant_hz": _per_joint(dom), "saturation_ratio": _per_joint(sat),
                  "hp_rms_Nm": _per_joint(hp_rms), "hp_tv_rate_Nm_s": _per_joint(hp_tv),
                  "transient_hp_rms_Nm": _per_joint(hp_rms_transient)},
        "all": {"tv_rate_Nm_s": float(np.sum(tv)), "tv_worst_joint": _worst_joint(tv),
                "rms_rate_Nm_s": _nanmax(rr), "hf_ratio": _nanmax(share), "hf_worst_joint": _worst_joint(share),
                "dominant_hz": (float(dom[JOINT_NAMES.index(worst)]) if worst else math.nan),
                "saturation_ratio": _nanmax(sat), "hp_rms_Nm": _nanmax(hp_rms), "hp_rms_worst_joint": worst,
                "hp_tv_rate_Nm_s": float(np.sum(hp_tv)), "transient_hp_rms_Nm": _nanmax(hp_rms_transient),
                "steady_s": float(steady.sum() * run.control_period)},
    }


@lru_cache(maxsize=4)
def _gravity_model(plant: str):
    return PandaModel(load_preset(plant))


def _gravity_torque(run: RunData) -> tuple[np.ndarray | None, str | None]:
    """g(q) of every sample from the run's plant preset, or (None, why not)."""
    plant = run.config.get("plant") if isinstance(run.config.get("plant"), dict) else {}
    name = plant.get("name") or run.plant
    try:
        model = _gravity_model(str(name))
    except Exception as exc:  # a preset of another machine: the other metrics still stand
        return None, f"energy above gravity not computed: plant preset '{name}' not loadable here ({exc})"
    return model.gravity_many(run.q), None


def _energy_metrics(run: RunData, gravity: np.ndarray | None) -> dict:
    en = m.effort_energy(run.t, run.tau)
    wk = m.mechanical_work(run.t, run.tau, run.qd)
    gf = (m.effort_energy_about(run.t, run.tau, gravity) if gravity is not None
          else np.full(N_JOINTS, np.nan))
    return {"joint": {"effort_energy_N2m2s": _per_joint(en), "work_J": _per_joint(wk),
                      "gravity_free_energy_N2m2s": _per_joint(gf)},
            "all": {"effort_energy_N2m2s": float(np.sum(en)), "work_J": float(np.sum(wk)),
                    "gravity_free_energy_N2m2s": float(np.sum(gf))}}


def _tracking_metrics(run: RunData, ee: np.ndarray, ee_ref: np.ndarray) -> dict:
    e = run.q_ref - run.q
    ee_err = np.linalg.norm(ee_ref - ee, axis=1)
    iae = m.iae(run.t, e)
    rmse = m.rmse(e)
    mx = np.max(np.abs(e), axis=0)
    return {"joint": {"iae_rad_s": _per_joint(iae), "rmse_rad": _per_joint(rmse), "max_abs_error_rad": _per_joint(mx)},
            "all": {"iae_rad_s": float(np.sum(iae)), "rmse_rad": float(np.sqrt(np.mean(rmse ** 2))),
                    "max_abs_error_rad": float(np.max(mx))},
            "ee": {"rmse_m": m.rmse(ee_err), "iae_m_s": m.iae(run.t, ee_err), "max_error_m": float(np.max(ee_err))}}


def _push_window(run: RunData, d: Disturbance, segments: list[Segment], p: AnalysisParameters,
                 clip_at_segment: bool) -> tuple[float, float]:
    t_off = d.t_off if d.t_off is not None else float(run.t[-1])
    end = min(t_off + p.metrics.recovery_timeout_s, float(run.t[-1]))
    for other in run.disturbances:
        if other.t_on > d.t_on:
            end = min(end, other.t_on)
            break
    if clip_at_segment:
        for s in segments:
            if s.t_start > t_off:
                end = min(end, s.t_start)
                break
    return t_off, max(end, t_off)


def _disturbance_metrics(run: RunData, d: Disturbance, window: tuple[float, float], dev: np.ndarray,
                         ee_dev: np.ndarray, p: AnalysisParameters, base_tau: np.ndarray | None = None) -> dict:
    """One push's metrics; ``dev`` and ``ee_dev`` against the baseline; ``base_tau`` the twin's applied torque at
    the run's stamps (None: no twin, so no torque excess)."""
    mp = p.metrics
    t = run.t
    t_off, t_end = window
    timeout = t_end - t_off
    peak = m.peak_deviation(t, dev, d.t_on, t_end)
    rec_j = m.recovery_time(t, dev, t_off, mp.recovery_band_rad, timeout)
    rec = m.recovery_time_all(t, dev, t_off, mp.recovery_band_rad, timeout)
    diae = m.disturbance_iae(t, dev, d.t_on, t_end)
    frac = {f"recovery_{round(100 * f)}_s": m.peak_recovery_time(t, dev, d.t_on, t_off, t_end, f)
            for f in RECOVERY_FRACTIONS}
    mask = (t >= d.t_on) & (t <= t_end)
    sat = m.saturation_ratio(run.tau[mask], TAU_MAX, mp.saturation_tol) if mask.any() else np.full(N_JOINTS, np.nan)
    tv = (m.total_variation_rate(t[mask], run.tau[mask]) if mask.sum() > 1 else np.full(N_JOINTS, np.nan))
    # what the push added to the torque's variation: the window's TV minus the twin's over the same samples
    excess = (tv - m.total_variation_rate(t[mask], base_tau[mask]) if base_tau is not None and mask.sum() > 1
              else np.full(N_JOINTS, np.nan))
    ee_peak = m.peak_deviation(t, ee_dev, d.t_on, t_end)
    ee_rec = m.recovery_time(t, ee_dev, t_off, mp.ee_band_m, timeout)
    duration = t_off - d.t_on
    return {
        "index": d.index, "link": d.link, "force_N": list(d.force), "force_norm_N": d.force_norm,
        "t_on": d.t_on, "t_off": d.t_off, "duration_s": duration, "window_end": t_end, "source": d.source,
        "joint": {"peak_deviation_rad": _per_joint(peak), "recovery_time_s": _per_joint(rec_j),
                  "iae_rad_s": _per_joint(diae), "saturation_ratio": _per_joint(sat),
                  "tv_rate_Nm_s": _per_joint(tv), "tv_rate_excess_Nm_s": _per_joint(excess)},
        "all": {"peak_deviation_rad": _nanmax(peak), "peak_joint": _worst_joint(peak), "recovery_time_s": rec,
                "response_time_s": duration + rec if not math.isnan(rec) else math.nan,
                "recovered": not math.isnan(rec), "iae_rad_s": float(np.sum(diae)), **frac,
                "saturation_ratio": _nanmax(sat), "tv_rate_Nm_s": float(np.nansum(tv)) if np.isfinite(tv).any()
                else math.nan,
                "tv_rate_excess_Nm_s": float(np.sum(excess)) if np.isfinite(excess).all() else math.nan},
        "ee": {"peak_deviation_m": ee_peak, "recovery_time_s": ee_rec, "recovered": not math.isnan(ee_rec)},
    }


@lru_cache(maxsize=1)
def _robot_limits() -> dict:
    return load_limits()  # config/robot/panda_limits.yaml, read once


def _admissibility(run: RunData, kin) -> dict:
    """Would a real Panda accept the run: the first violation of each robot limit, from the truth, and the
    verdict over the limits torque control enforces (docs/design.md, Admissibility).

    What the robot would have received decides the torque-rate check: on the raw interface the applied
    torque, from tick 1 (the raw plant starts from τ = 0, which no robot does: it holds itself); on fci the
    command, unless the scenario rate-limits it as libfranka does (then it complies by construction).

    ``answer_latency``: on an engine with a node graph, the sim's record of each answer's wall-clock latency
    against the 1 ms slot (:func:`panda_bench_sim.limits.answer_latency`); reported, not counted in the
    verdict: it measures this machine's Python and DDS stack, not the law (None: the in-process engine
    calls the law directly)."""
    limits = _robot_limits()
    latency = run.status.get("answer_latency") if run.status else None
    scenario = scenario_data(run)
    fci = scenario.get("interface") == "fci"
    limited = (scenario.get("actuation") or {}).get("torque_rate_limit") is not None
    k = 0 if fci else 1
    if run.t.size - k < 3:
        return {"admissible": None, "first_violation": "too short to check", "violations": {}, "torque_rate_on": "",
                "answer_latency": latency}
    commanded = run.command if run.command.shape == run.tau.shape and np.array_equal(run.command_t, run.t) else None
    sent = commanded if fci else run.tau
    rate_on = ("not checked: rate-limited as by libfranka" if fci and limited else
               "not checked: no effort_command" if sent is None else
               "effort_command (fci: without gravity)" if fci else "applied torque, from tick 1")
    q, qd = run.q[k:], run.qd[k:]
    ee_v, ee_w = kin.twists_many(q, qd)
    found = first_violations(run.t[k:], q, qd, run.tau[k:], limits, tau_sent=None if sent is None else sent[k:],
                             ee_v=ee_v, ee_w=ee_w,
                             check_rate=not (fci and limited) and sent is not None)
    first = verdict(found, limits)
    return {"admissible": first is None, "first_violation": "" if first is None else str(first),
            "violations": {name: None if v is None else asdict(v) for name, v in found.items()},
            "torque_rate_on": rate_on, "answer_latency": latency}


def _latency_summary(latency: dict | None) -> dict:
    """The summary's answer-latency fields (NaN and None without a node graph)."""
    if not latency:
        return {"answer_latency_p99_us": float("nan"), "answer_slot_misses": None}
    return {"answer_latency_p99_us": latency["p99_us"], "answer_slot_misses": latency["misses"]}


def scenario_data(run: RunData) -> dict:
    """The run's scenario as recorded (its file's text in the bag's configuration); {} for the ideal plant."""
    scenario = run.config.get("scenario")
    text = scenario.get("text") if isinstance(scenario, dict) else None
    try:
        data = parse_yaml(text) if text else {}
    except yaml.YAMLError:
        return {}
    return data if isinstance(data, dict) else {}


def _summary(run: RunData, segs: list[dict], jitter: dict, energy: dict, tracking: dict, dist: list[dict]) -> dict:
    moves = [s for s in segs if s["kind"] == "move"]
    ttr = np.array([s["all"]["time_to_reach_s"] for s in moves], dtype=float)
    reached = int(np.isfinite(ttr).sum())
    # a missed move is charged its whole segment (the longest it could have taken), so misses cannot make a
    # controller look faster
    charged = np.where(np.isfinite(ttr), ttr, [s["t_end"] - s["t_start"] for s in moves]) if moves else ttr
    last = segs[-1] if segs else None
    cycle = math.nan
    if last is not None and not math.isnan(last["all"]["time_to_reach_s"]):
        cycle = last["t_start"] + last["all"]["time_to_reach_s"] - float(run.t[0])
    rec = np.array([d["all"]["recovery_time_s"] for d in dist], dtype=float)
    lag = [s["all"]["time_to_reach_after_reference_s"] for s in moves]
    resp = np.array([d["all"]["response_time_s"] for d in dist], dtype=float)
    return {
        "moves": len(moves), "moves_reached": reached, "moves_all_reached": bool(moves) and reached == len(moves),
        "time_to_reach_mean_s": _nanmean(ttr), "time_to_reach_max_s": _strict_max(ttr),
        "time_to_reach_charged_mean_s": _nanmean(charged),
        "time_to_reach_after_reference_mean_s": _nanmean(lag),
        "time_to_reach_after_reference_max_s": _strict_max(lag),
        "ee_time_to_reach_mean_s": _nanmean([s["ee"]["time_to_reach_s"] for s in moves]),
        "rise_time_mean_s": _nanmean([s["all"]["rise_time_s"] for s in moves]),
        "settling_time_rel_mean_s": _nanmean([s["all"]["settling_time_rel_s"] for s in moves]),
        "overshoot_max_pct": _nanmax([s["all"]["overshoot_pct"] for s in moves]),
        "steady_state_error_max_rad": _nanmax([s["all"]["steady_state_error_rad"] for s in segs]),
        "ee_steady_state_error_max_m": _nanmax([s["ee"]["steady_state_error_m"] for s in segs]),
        "rmse_rad": tracking["all"]["rmse_rad"], "ee_rmse_m": tracking["ee"]["rmse_m"],
        "iae_rad_s": tracking["all"]["iae_rad_s"],
        "itae_rad_s2": float(sum(s["all"]["itae_rad_s2"] for s in segs)),
        "ise_rad2_s": float(sum(s["all"]["ise_rad2_s"] for s in segs)),
        "cycle_time_s": cycle,
        "tv_rate_Nm_s": jitter["all"]["tv_rate_Nm_s"], "tv_worst_joint": jitter["all"]["tv_worst_joint"],
        "hf_ratio": jitter["all"]["hf_ratio"], "hf_worst_joint": jitter["all"]["hf_worst_joint"],
        "dominant_hz": jitter["all"]["dominant_hz"], "rms_rate_Nm_s": jitter["all"]["rms_rate_Nm_s"],
        "saturation_ratio": jitter["all"]["saturation_ratio"],
        "effort_energy_N2m2s": energy["all"]["effort_energy_N2m2s"], "work_J": energy["all"]["work_J"],
        "gravity_free_energy_N2m2s": energy["all"]["gravity_free_energy_N2m2s"],
        "hp_rms_Nm": jitter["all"]["hp_rms_Nm"], "hp_rms_worst_joint": jitter["all"]["hp_rms_worst_joint"],
        "transient_hp_rms_Nm": jitter["all"]["transient_hp_rms_Nm"],
        "hp_tv_rate_Nm_s": jitter["all"]["hp_tv_rate_Nm_s"],
        "deviation_iae_mean_rad_s": _nanmean([d["all"]["iae_rad_s"] for d in dist]),
        "recovery_50_mean_s": _nanmean([d["all"]["recovery_50_s"] for d in dist]),
        "recovery_90_mean_s": _nanmean([d["all"]["recovery_90_s"] for d in dist]),
        "pushes_recovered_90": int(sum(math.isfinite(d["all"]["recovery_90_s"]) for d in dist)),
        "pushes": len(dist), "pushes_recovered": int(sum(d["all"]["recovered"] for d in dist)),
        "push_times_s": [d["t_on"] for d in dist],
        "recovery_time_mean_s": _nanmean(rec), "response_time_mean_s": _nanmean(resp),
        "response_times_s": resp.tolist(),
        "peak_deviation_max_rad": _nanmax([d["all"]["peak_deviation_rad"] for d in dist]),
        "ee_peak_deviation_max_m": _nanmax([d["ee"]["peak_deviation_m"] for d in dist]),
        "push_tv_excess_mean_Nm_s": _nanmean([d["all"]["tv_rate_excess_Nm_s"] for d in dist]),
    }


def analyze_run(run: RunData, params: AnalysisParameters, baseline: RunData | None = None) -> RunAnalysis:
    """All metrics of one run; ``baseline`` is its undisturbed twin (see :func:`find_baseline`) or None."""
    warn = list(run.warnings)
    urdf, note = run_urdf(run)
    if note:
        warn.append(note)
    kin = run_kinematics(urdf)
    link = params.ee_link
    ee = kin.positions_many(run.q, link)
    ee_ref = reference_positions(urdf, run.q_ref, link)
    segments = goal_segments(run, params)
    targets = kin.positions_many(np.array([s.target for s in segments]).reshape(-1, N_JOINTS), link)
    segs = [_segment_metrics(run, s, ee, ee_ref, targets[k], params) for k, s in enumerate(segments)]
    jitter = _jitter_metrics(run, segments, params)
    gravity, note = _gravity_torque(run)
    if note:
        warn.append(note)
    energy = _energy_metrics(run, gravity)
    tracking = _tracking_metrics(run, ee, ee_ref)
    admissibility = _admissibility(run, kin)

    if baseline is not None:
        at = np.searchsorted(baseline.stamp_ns, run.stamp_ns)
        base_q, base_tau = baseline.q[at], baseline.tau[at]
        base_ee = kin.positions_many(base_q, link)
        base_name = baseline.name
    else:
        base_q, base_ee, base_name, base_tau = run.q_ref, ee_ref, "reference", None
    dev = base_q - run.q
    ee_dev = np.linalg.norm(base_ee - ee, axis=1)
    windows, dist = [], []
    for d in run.disturbances:
        if d.t_on > run.t[-1]:
            continue
        w = _push_window(run, d, segments, params, clip_at_segment=baseline is None)
        windows.append(w)
        dist.append(_disturbance_metrics(run, d, w, dev, ee_dev, params, base_tau))

    cfg = run.config
    controller_cfg = cfg.get("controller") if isinstance(cfg.get("controller"), dict) else {}
    metrics = {
        "run": run.name, "bag": str(run.path), "controller": run.controller, "task": run.task, "plant": run.plant,
        "engine": cfg.get("engine"), "mode": cfg.get("mode"), "seed": cfg.get("seed"), "scenario": run.scenario,
        # accuracy and robustness are measured on the truth; jitter on the applied torque
        "state_source": "ground_truth/joint_states" if run.truth else "joint_states",
        "controller_params": controller_cfg.get("params"),
        "status": run.run_status, "reason": run.failure_reason if run.run_status != "completed" else "",
        "truncated": run.truncated, "duration_s": run.duration, "ticks": int(run.t.size),
        "control_period_s": run.control_period, "reference_interpolation": run.reference.interpolation,
        "ee_link": link, "urdf": urdf, "push_baseline": base_name, "warnings": warn,
        "summary": {**_summary(run, segs, jitter, energy, tracking, dist),
                    "admissible": admissibility["admissible"], "first_violation": admissibility["first_violation"],
                    **_latency_summary(admissibility["answer_latency"])},
        "admissibility": admissibility, "segments": segs, "tracking": tracking, "jitter": jitter, "energy": energy,
        "disturbances": dist,
        "parameters": params.as_dict(),
    }
    return RunAnalysis(run, metrics, segments, ee, ee_ref, base_q, base_ee, base_name, windows,
                       None if baseline is None else baseline.path)


def result_metrics(run: RunData, params: AnalysisParameters | None = None) -> dict:
    """What a run's result carries when the run is analysed where it ran (``RunSpec.analyze``, the tuner's
    runs): the summary of :func:`analyze_run` (pushes against the reference: a run alone has no twin),
    its warnings, each joint's lowest and highest position (rad, the truth) for limit checks, and whether a
    real Panda would accept it (``admissible``: True, False or None when too short to judge; the first
    limit it broke)."""
    metrics = analyze_run(run, params or load_parameters()).metrics
    adm = metrics["admissibility"]
    return {"summary": metrics["summary"], "warnings": metrics["warnings"],
            "q_lowest": run.q.min(axis=0).tolist(), "q_highest": run.q.max(axis=0).tolist(),
            "admissible": adm["admissible"], "first_violation": adm["first_violation"]}


# ---------------------------------------------------------------------------------- suite
def _same_reference(a: RunData, b: RunData) -> bool:
    ra, rb = a.reference, b.reference
    if ra.times.shape != rb.times.shape or ra.positions.shape != rb.positions.shape:
        return False
    if not (np.array_equal(ra.times, rb.times) and np.array_equal(ra.positions, rb.positions)):
        return False
    return ra.interpolation == rb.interpolation


def find_baseline(run: RunData, candidates: list[RunData]) -> RunData | None:
    """The undisturbed twin of a run with pushes: the run recorded as its twin (``twin_of``, see
    :mod:`panda_bench_tasks.twins`), else any run of the same controller, parameters, plant, scenario, seed and
    reference without pushes; either covering every stamp of ``run`` (lockstep runs on one schedule share
    their stamps)."""
    if not run.disturbances:
        return None
    ctrl = run.config.get("controller")
    ordered = sorted(candidates, key=lambda c: c.twin_of != run.name)  # its own twin first
    for c in ordered:
        if (c is run or c.disturbances or c.controller != run.controller or c.plant != run.plant
                or c.scenario != run.scenario or c.seed != run.seed):
            continue
        if c.config.get("controller") != ctrl or c.config.get("initial_pose") != run.config.get("initial_pose"):
            continue
        if not _same_reference(run, c):
            continue
        idx = np.searchsorted(c.stamp_ns, run.stamp_ns)
        if idx.size and idx[-1] < c.stamp_ns.size and np.array_equal(c.stamp_ns[idx], run.stamp_ns):
            return c
    return None


@dataclass
class SuiteAnalysis:
    """Every run's analysis plus what could not be analysed."""

    results: Results
    params: AnalysisParameters
    runs: list[RunAnalysis]
    errors: list[tuple[str, str]]   # (bag, problem) for runs whose metrics could not be computed
    failed: list[dict]
    twins: list[str] = field(default_factory=list)  # undisturbed twins, used as push baselines only
    # What is computed from the runs once and reused by several sections (the study statistics).
    derived: dict = field(default_factory=dict, repr=False, compare=False)

    def by_controller(self, completed_only: bool = False) -> dict[str, list[RunAnalysis]]:
        """Runs grouped by controller in the paper's order; ``completed_only`` drops failed/cut-off runs."""
        out: dict[str, list[RunAnalysis]] = {}
        for ra in self.runs:
            if completed_only and ra.run.run_status != "completed":
                continue
            out.setdefault(ra.run.controller, []).append(ra)
        return dict(sorted(out.items(), key=lambda kv: controller_order(kv[0])))

    def controller_summary(self) -> dict[str, dict]:
        """Per controller over its completed runs: mean of the runs' summary values, worst for maxima."""
        out = {}
        for ctrl, ras in self.by_controller(completed_only=True).items():
            s = [ra.metrics["summary"] for ra in ras]

            def mean(key):
                return _nanmean([x[key] for x in s])

            def worst(key):
                return _nanmax([x[key] for x in s])

            out[ctrl] = {
                "runs": len(ras), "tasks": sorted({ra.run.task for ra in ras}),
                "moves": sum(x["moves"] for x in s), "moves_reached": sum(x["moves_reached"] for x in s),
                "time_to_reach_mean_s": mean("time_to_reach_mean_s"), "rmse_rad": mean("rmse_rad"),
                "ee_rmse_m": mean("ee_rmse_m"), "steady_state_error_max_rad": worst("steady_state_error_max_rad"),
                "overshoot_max_pct": worst("overshoot_max_pct"), "tv_rate_Nm_s": mean("tv_rate_Nm_s"),
                "hf_ratio": mean("hf_ratio"), "saturation_ratio": worst("saturation_ratio"),
                "effort_energy_N2m2s": mean("effort_energy_N2m2s"),
                "pushes": sum(x["pushes"] for x in s), "pushes_recovered": sum(x["pushes_recovered"] for x in s),
                "recovery_time_mean_s": _nanmean([v for x in s if x["pushes"] for v in
                                                  [x["recovery_time_mean_s"]]]),
                "response_time_mean_s": _nanmean([v for x in s for v in x["response_times_s"]]),
                "peak_deviation_max_rad": worst("peak_deviation_max_rad"),
                "time_to_reach_after_reference_mean_s": mean("time_to_reach_after_reference_mean_s"),
                "hp_rms_Nm": mean("hp_rms_Nm"), "hp_tv_rate_Nm_s": mean("hp_tv_rate_Nm_s"),
                "gravity_free_energy_N2m2s": mean("gravity_free_energy_N2m2s"),
                "deviation_iae_mean_rad_s": _nanmean([x["deviation_iae_mean_rad_s"] for x in s if x["pushes"]]),
                "recovery_50_mean_s": _nanmean([x["recovery_50_mean_s"] for x in s if x["pushes"]]),
                "recovery_90_mean_s": _nanmean([x["recovery_90_mean_s"] for x in s if x["pushes"]]),
                "admissible_runs": sum(x["admissible"] is True for x in s),
            }
        return out

    def as_dict(self) -> dict:
        return {
            "parameters": self.params.as_dict(), "parameter_source": self.params.source,
            "runs": [ra.metrics for ra in self.runs],
            "controllers": self.controller_summary(),
            "skipped": [{"bag": s.path, "reason": s.reason} for s in self.results.skipped]
            + [{"bag": b, "reason": r} for b, r in self.errors],
            "failed": self.failed,
        }


def controller_order(name: str) -> tuple[int, str]:
    """Sort key of a controller in the report: the paper's order, then the others by name."""
    order = list(PAPER_LABELS)
    return (order.index(name) if name in order else len(order), name)


def analyze_results(results: Results, params: AnalysisParameters) -> SuiteAnalysis:
    """Analyse every loaded run; a run whose metrics fail is reported, never fatal. Undisturbed twins
    (``twin_of``) are their runs' push baselines, not runs of their own: they enter no table or statistic."""
    runs, errors = [], []
    own = [r for r in results.runs if not r.twin_of]
    for run in sorted(own, key=lambda r: (controller_order(r.controller), r.task, r.name)):
        try:
            runs.append(analyze_run(run, params, find_baseline(run, results.runs)))
        except Exception as exc:  # one bad run must not hide the others
            errors.append((str(run.path), f"metrics failed: {type(exc).__name__}: {exc}"))
    twins = sorted(r.name for r in results.runs if r.twin_of)
    return SuiteAnalysis(results, params, runs, errors, results.failed_runs(), twins)


# ---------------------------------------------------------------------------------- a results folder, in parallel
#: The name :mod:`panda_bench_tasks.twins` gives a run's undisturbed twin: ``<run>-twin``. Only a hint of which bags
#: to analyse together; the baseline itself is always :func:`find_baseline`'s answer over the whole folder.
TWIN_SUFFIX = "-twin"


def report_pool(workers: int) -> Executor | None:
    """A pool of ``workers`` processes (None for 1: work in this process), forks of the report's fork server,
    which has the analysis and matplotlib imported (:mod:`.workers`)."""
    return job_pool(workers)


def _analyze_group(job) -> list[tuple]:
    """A worker's job: load a few bags (a run and its twin), analyse each run that is not a twin against the
    baseline :func:`find_baseline` finds among them, and return per bag (path, the run without its samples or
    why it was skipped, its analysis without samples or a "metrics failed" message or None for a twin, the
    baseline's path or None). A run named in ``keep`` pickles its whole analysis into ``keep_dir`` first."""
    paths, params, keep, keep_dir = job
    loaded = [(p, try_load_bag(p)) for p in paths]
    runs = [r for _, r in loaded if isinstance(r, RunData)]
    out = []
    for path, run in loaded:
        if isinstance(run, SkippedBag):
            out.append((path, run, None, None))
            continue
        result = base = None
        lean = run.without_samples()
        if not run.twin_of:
            base = find_baseline(run, runs)
            save = _saved_path(keep_dir, path) if run.name in keep else None
            result = _analysis_or_error(run, params, base, save)
            if isinstance(result, RunAnalysis):
                result.run = lean  # one copy of the run in the answer
        out.append((path, lean, result, None if base is None else base.path))
    release_memory()
    return out


def release_memory() -> None:
    """Give the freed heap back to the system after a job (glibc keeps it otherwise, and a worker's size
    would stay at its largest job's)."""
    try:
        import ctypes  # lazy: only the worker processes of a report trim their heap

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def _ends_only(run: RunData) -> None:
    """Drop a run's stamps but the first and the last, once no baseline is matched on them any more (a run
    without samples keeps ``t[-1]`` and the duration; 280 runs' stamps are 130 MB)."""
    run.stamp_ns, run.t = run.stamp_ns[[0, -1]], run.t[[0, -1]]


def _analysis_or_error(run: RunData, params: AnalysisParameters, baseline: RunData | None,
                       save: Path | None = None):
    """The run's analysis without its samples (``save``: the whole one pickled there first), or why not."""
    try:
        full = analyze_run(run, params, baseline)
    except Exception as exc:  # one bad run must not hide the others
        return f"metrics failed: {type(exc).__name__}: {exc}"
    lean = full.without_samples()
    if save is not None:
        with open(save, "wb") as f:
            pickle.dump(full, f, protocol=pickle.HIGHEST_PROTOCOL)
        lean.saved = save
    return lean


def _saved_path(keep_dir: Path, bag: Path) -> Path:
    return Path(keep_dir) / f"{hashlib.sha1(str(bag).encode()).hexdigest()[:20]}.pickle"


def saved_analysis(path: Path) -> RunAnalysis:
    """A run's whole analysis as its job pickled it (:func:`analyze_folder` ``keep``)."""
    with open(path, "rb") as f:
        return pickle.load(f)


def reanalyze(run_path: Path, baseline_path: Path | None, params: AnalysisParameters) -> RunAnalysis:
    """A run's whole analysis (with its signals) from its bag and its baseline's: the same values as the
    first time (the analysis is a function of the bags)."""
    run = try_load_bag(run_path)
    base = None if baseline_path is None else try_load_bag(baseline_path)
    if isinstance(run, SkippedBag) or isinstance(base, SkippedBag):
        raise RuntimeError(f"{run_path}: the bag changed since it was analysed")
    return analyze_run(run, params, base)


def _reanalyze_job(job):
    run_path, baseline_path, params = job
    run = try_load_bag(run_path)
    base = None if baseline_path is None else try_load_bag(baseline_path)
    if isinstance(run, SkippedBag) or isinstance(base, SkippedBag):
        return f"metrics failed: the bag changed while it was analysed ({run_path})"
    return _analysis_or_error(run, params, base)


def analyze_folder(root, params: AnalysisParameters, pool: Executor | None = None, keep=None,
                   keep_dir: Path | None = None) -> SuiteAnalysis:
    """:func:`analyze_results` of :func:`~.bag.load_results` (the same runs, metrics, errors and order), in a
    fraction of the memory and on ``pool``'s processes: each job loads a run with its twin (``<run>-twin``),
    analyses it and returns its metrics without the per-tick arrays (:meth:`RunAnalysis.without_samples`),
    so no process holds more than a few runs. A run whose baseline over the whole folder is not the one its
    job found (a baseline under another name) is analysed again against it.

    ``keep`` (a function of the summary.json rows giving run names) and ``keep_dir``: the jobs of those runs also
    pickle each one's whole analysis into ``keep_dir`` (``RunAnalysis.saved``, :func:`saved_analysis`), so that
    its figures need not analyse it again (a run analysed again keeps no saved copy).

    Raises :class:`~.bag.BagError` when ``root`` does not exist or holds no bag at all."""
    folder = results_folder(root)
    by_name: dict[str, Path] = {}
    for b in folder.bags:
        by_name.setdefault(run_name(b), b)
    groups, taken = [], set()
    for b in folder.bags:
        if b in taken:
            continue
        twin = by_name.get(run_name(b) + TWIN_SUFFIX)
        group = [b] + ([twin] if twin is not None and twin not in taken and twin != b else [])
        taken.update(group)
        groups.append(group)
    kept = set(keep(folder.summary)) if keep is not None and keep_dir is not None else set()
    # the jobs whose runs save their analysis (and will draw figures) first: the long jobs at the start
    groups.sort(key=lambda g: run_name(g[0]) not in kept)
    jobs = [(g, params, kept, keep_dir) for g in groups]
    done = pool.map(_analyze_group, jobs) if pool is not None else map(_analyze_group, jobs)
    loaded: dict[Path, RunData | SkippedBag] = {}
    analysed: dict[Path, object] = {}
    used: dict[Path, Path | None] = {}
    for entries in done:
        for path, run, result, base in entries:
            loaded[path] = run
            if result is not None:
                analysed[path], used[path] = result, base
    runs = [loaded[b] for b in folder.bags if isinstance(loaded[b], RunData)]
    # The baseline over the whole folder (what analyze_results uses): where it is not the job's, again.
    again = []
    for run in runs:
        if run.twin_of or not run.disturbances:
            continue
        base = find_baseline(run, runs)
        want = None if base is None else base.path
        if used[run.path] != want:
            again.append((run.path, want, params))
    for run in runs:
        _ends_only(run)
    if again:
        redone = pool.map(_reanalyze_job, again) if pool is not None else map(_reanalyze_job, again)
        for (path, _, _), result in zip(again, redone):
            if isinstance(result, RunAnalysis):
                result.run = loaded[path]
            analysed[path] = result
    results = Results(folder.root, runs, list(folder.missing) + [loaded[b] for b in folder.bags
                                                                   if isinstance(loaded[b], SkippedBag)],
                      folder.summary, folder.summary_problem)
    out, errors = [], []
    own = [r for r in runs if not r.twin_of]
    for run in sorted(own, key=lambda r: (controller_order(r.controller), r.task, r.name)):
        result = analysed[run.path]
        if isinstance(result, str):
            errors.append((str(run.path), result))
        else:
            out.append(result)
    twins = sorted(r.name for r in runs if r.twin_of)
    return SuiteAnalysis(results, params, out, errors, results.failed_runs(), twins)

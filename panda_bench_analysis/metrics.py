"""Controller-benchmark metrics as plain functions of numpy arrays.

Conventions (shared by every function in this module)
-----------------------------------------------------
* ``t`` is a 1-D array of sample times in seconds.  It must be finite and
  strictly increasing; sampling need not be uniform.  Integrals use the
  trapezoid rule (:func:`numpy.trapezoid`) on the given samples.
* Signals ``y``, ``e``, ``tau``, ``qd`` have shape ``(N,)`` or ``(N, J)``
  (``J`` joints, one column per joint) with ``N == len(t)``.  Functions work
  per column: a 2-D input gives a float array of shape ``(J,)``, a 1-D input
  gives a Python ``float`` (or ``bool``).
* Per-joint parameters (``y0``, ``y_final``, ``band``, ``tau_max``) may be
  scalars or arrays broadcastable to ``(J,)``.
* Quantities that are undefined for the data at hand (a response that never
  settles, a step of zero size, an empty time window, ...) are returned as
  ``NaN``; nothing is raised for them.  Malformed input (empty arrays, shape
  mismatches, non-monotonic time, negative bands, ...) raises
  :class:`ValueError` with a message naming the offending argument.
* Units: angles in rad, positions in m, torques in N·m, times in s.  Error
  integrals carry the signal's unit times seconds (e.g. IAE in rad·s).

"Band held until the end" definition
------------------------------------
:func:`settling_time`, :func:`time_to_reach` and :func:`recovery_time` share
one discrete definition.  Within the analysed window, let ``k`` be the index
of the LAST sample whose deviation is outside the band (``|dev| > band``;
NaN samples count as outside).  The result is ``t[k + 1] - t_ref``, i.e. the
time of the first sample after that last violation, measured from the
window's reference time ``t_ref``.  It is ``0`` if no sample in the window is
outside the band, and ``NaN`` if the last sample of the window is outside
(the band is never held until the end).  The result is therefore quantised
to the sample grid and is at most one sample interval later than the exact
continuous-time crossing.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal as _sps

__all__ = [
    "MetricParameters",
    "iae",
    "ise",
    "itae",
    "rmse",
    "steady_state_error",
    "rise_time",
    "settling_time",
    "settling_time_relative",
    "overshoot_percent",
    "time_to_reach",
    "time_to_reach_all",
    "total_variation_rate",
    "rms_rate",
    "high_frequency_ratio",
    "highpass",
    "highpass_rms",
    "highpass_tv_rate",
    "highpass_share",
    "windows_mask",
    "dominant_frequency",
    "peak_deviation",
    "recovery_time",
    "recovery_time_all",
    "recovered",
    "peak_recovery_time",
    "disturbance_iae",
    "saturation_ratio",
    "effort_energy",
    "effort_energy_about",
    "mechanical_work",
    "period_jitter",
    "latency_stats",
]


# ---------------------------------------------------------------------------
# Default parameters
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MetricParameters:
    """Every default metric parameter in one place.

    Write ``MetricParameters().as_dict()`` next to computed numbers so results
    state the parameters they were computed with.

    Attributes
    ----------
    abs_band_rad : float
        Absolute joint-space settling / reach band, rad (0.01).
    rel_band : float
        Relative settling band as a fraction of the step size (0.02 = 2 %).
    ee_band_m : float
        End-effector position band, m (0.001).
    steady_window_s : float
        Window at the end of a segment for the steady-state error, s (0.5).
    hf_cutoff_hz : float
        Cutoff of the high-pass jitter (:func:`highpass_rms`, :func:`highpass_share`,
        :func:`highpass_tv_rate`) and the lowest frequency the analysis gives
        :func:`dominant_frequency`, Hz (10.0).
    highpass_order : int
        Order of the Butterworth high-pass of the jitter measures (4).
    welch_nperseg : int
        Welch segment length of :func:`dominant_frequency`, samples (1024; clipped to the signal length).
    recovery_band_rad : float
        Band for :func:`recovery_time` after a disturbance, rad (0.01).
    recovery_timeout_s : float
        Window after the disturbance ends in which recovery must happen, s (3.0).
    saturation_tol : float
        Tolerance for :func:`saturation_ratio`, N·m (1e-9).
    startup_s : float
        Start-up window the chatter measures leave out, s from the first sample (0.5).
    transient_s : float
        Window after each move's start and after each push's end the chatter measures leave out, s (0.5).
    """

    abs_band_rad: float = 0.01
    rel_band: float = 0.02
    ee_band_m: float = 0.001
    steady_window_s: float = 0.5
    hf_cutoff_hz: float = 10.0
    highpass_order: int = 4
    welch_nperseg: int = 1024
    recovery_band_rad: float = 0.01
    recovery_timeout_s: float = 3.0
    saturation_tol: float = 1e-9
    startup_s: float = 0.5
    transient_s: float = 0.5

    def as_dict(self) -> dict:
        """Return the parameters as a plain ``{name: value}`` dict."""
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------
# Private helpers
# ---------------------------------------------------------------------------


def _time(t) -> np.ndarray:
    """Validate a time vector: 1-D, non-empty, finite, strictly increasing."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must be 1-D, got shape {t.shape}")
    if t.size == 0:
        raise ValueError("t is empty")
    if not np.all(np.isfinite(t)):
        raise ValueError("t contains non-finite values")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t must be strictly increasing")
    return t


def _signal(x, n: int | None, name: str) -> tuple[np.ndarray, bool]:
    """Return ``x`` as a float (N, J) array and whether it was 1-D.

    ``n`` is the required number of samples (``len(t)``), or ``None`` for no
    requirement other than non-empty.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        one_d = True
        x = x[:, None]
    elif x.ndim == 2:
        one_d = False
    else:
        raise ValueError(f"{name} must have shape (N,) or (N, J), got {x.shape}")
    if x.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if n is not None and x.shape[0] != n:
        raise ValueError(
            f"{name} has {x.shape[0]} samples but t has {n} "
            f"(shape {x.shape} vs ({n},))"
        )
    return x, one_d


def _ts(t, x, name: str) -> tuple[np.ndarray, np.ndarray, bool]:
    t = _time(t)
    x, one_d = _signal(x, t.size, name)
    return t, x, one_d


def _per_joint(value, j: int, name: str) -> np.ndarray:
    """Broadcast a scalar / per-joint parameter to shape (J,)."""
    v = np.asarray(value, dtype=float)
    try:
        return np.broadcast_to(v, (j,)).astype(float)
    except ValueError:
        raise ValueError(
            f"{name} with shape {v.shape} cannot be broadcast to {j} joint(s)"
        ) from None


def _band(band, j: int, name: str = "band") -> np.ndarray:
    b = _per_joint(band, j, name)
    if np.any(np.isnan(b)) or np.any(b < 0):
        raise ValueError(f"{name} must be non-negative, got {band!r}")
    return b


def _scalar(value, name: str) -> float:
    v = np.asarray(value, dtype=float)
    if v.ndim != 0 or not np.isfinite(v):
        raise ValueError(f"{name} must be a finite scalar, got {value!r}")
    return float(v)


def _out(values: np.ndarray, one_d: bool):
    """Scalar for 1-D input, (J,) array for 2-D input."""
    values = np.asarray(values)
    if one_d:
        return values[0].item()
    return values


def _hold_time(t: np.ndarray, dev: np.ndarray, band: np.ndarray,
               t_ref: float, t_stop: float | None = None) -> np.ndarray:
    """"Band held until the end" time (see module docstring), per column.

    ``dev`` is a non-negative deviation of shape (N, J); samples with
    ``t_ref <= t <= t_stop`` form the window.  Returns shape (J,).
    """
    mask = t >= t_ref
    if t_stop is not None:
        mask &= t <= t_stop
    tt = t[mask]
    j = dev.shape[1]
    if tt.size == 0:
        return np.full(j, np.nan)
    outside = ~(dev[mask] <= band)  # NaN counts as outside
    n = tt.size
    any_out = outside.any(axis=0)
    last_out = n - 1 - np.argmax(outside[::-1], axis=0)
    res = np.where(any_out, np.nan, 0.0)
    ok = any_out & (last_out < n - 1)
    res[ok] = tt[last_out[ok] + 1] - t_ref
    return res


def _window_trapz(t: np.ndarray, f: np.ndarray, a: float, b: float) -> np.ndarray:
    """Trapezoid integral of the samples ``f`` (N, J) over [a, b].

    The window is clipped to [t[0], t[-1]]; end points falling between
    samples are linearly interpolated, so the result is the exact integral
    of the piecewise-linear interpolant of the samples.
    """
    a = max(a, t[0])
    b = min(b, t[-1])
    if not b > a:
        return np.zeros(f.shape[1])

    def at(x):
        i = int(np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.size - 2))
        w = (x - t[i]) / (t[i + 1] - t[i])
        return f[i] * (1.0 - w) + f[i + 1] * w

    inner = (t > a) & (t < b)
    tt = np.concatenate(([a], t[inner], [b]))
    ff = np.vstack((at(a)[None, :], f[inner], at(b)[None, :]))
    return np.trapezoid(ff, tt, axis=0)


def _is_constant(x: np.ndarray) -> np.ndarray:
    """Per column: variation no larger than floating-point rounding."""
    scale = np.max(np.abs(x), axis=0)
    return np.ptp(x, axis=0) <= 64.0 * np.finfo(float).eps * scale


def _welch(t: np.ndarray, x: np.ndarray, nperseg: int | None,
           nfft: int | None = None):
    """Welch PSD of the mean-removed columns of ``x`` (N, J).

    Returns ``(f, P)`` with ``P`` of shape (F, J).  ``fs = 1 / median(dt)``;
    the samples are treated as uniformly spaced.
    """
    n = x.shape[0]
    fs = 1.0 / np.median(np.diff(t))
    if nperseg is None:
        nperseg = min(n, MetricParameters.welch_nperseg)
    nperseg = int(nperseg)
    if nperseg < 2:
        raise ValueError(f"nperseg must be >= 2, got {nperseg}")
    nperseg = min(nperseg, n)
    if nfft is not None:
        nfft = max(int(nfft), nperseg)
    xm = x - x.mean(axis=0)
    f, p = _sps.welch(xm.T, fs=fs, nperseg=nperseg, nfft=nfft, axis=-1)
    return f, np.atleast_2d(p).T


# ---------------------------------------------------------------------------
# Error integrals
# ---------------------------------------------------------------------------


def iae(t, e):
    """Integral of absolute error, ``IAE = ∫ |e(t)| dt`` over the whole of ``t``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s (strictly increasing).
    e : array_like, shape (N,) or (N, J)
        Error signal (unit U, e.g. rad).

    Returns
    -------
    float or ndarray, shape (J,)
        IAE in U·s (trapezoid rule; 0 for a single sample).
    """
    t, e, one_d = _ts(t, e, "e")
    return _out(np.trapezoid(np.abs(e), t, axis=0), one_d)


def ise(t, e):
    """Integral of squared error, ``ISE = ∫ e(t)² dt`` over the whole of ``t``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error signal (unit U).

    Returns
    -------
    float or ndarray, shape (J,)
        ISE in U²·s (trapezoid rule).
    """
    t, e, one_d = _ts(t, e, "e")
    return _out(np.trapezoid(e * e, t, axis=0), one_d)


def itae(t, e, t0=None):
    """Integral of time-weighted absolute error, ``ITAE = ∫ (t − t0) |e(t)| dt``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error signal (unit U).
    t0 : float, optional
        Time origin of the weight, s.  Defaults to ``t[0]`` (segment start).

    Returns
    -------
    float or ndarray, shape (J,)
        ITAE in U·s² (trapezoid rule over the whole of ``t``).
    """
    t, e, one_d = _ts(t, e, "e")
    t0 = t[0] if t0 is None else _scalar(t0, "t0")
    return _out(np.trapezoid((t - t0)[:, None] * np.abs(e), t, axis=0), one_d)


def rmse(e):
    """Root-mean-square error over samples, ``sqrt(mean(e_k²))``.

    This is a plain sample mean (no time weighting).

    Parameters
    ----------
    e : array_like, shape (N,) or (N, J)
        Error signal (unit U).

    Returns
    -------
    float or ndarray, shape (J,)
        RMSE in U.
    """
    e, one_d = _signal(e, None, "e")
    return _out(np.sqrt(np.mean(e * e, axis=0)), one_d)


def steady_state_error(t, e, window):
    """Mean absolute error over the last ``window`` seconds of the signal.

    ``mean(|e_k|)`` over the samples with ``t_k >= t[-1] - window`` (a sample
    mean, not time-weighted; the last sample is always included).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error signal (unit U).
    window : float
        Length of the final window, s (>= 0).  A window longer than the
        signal uses the whole signal.

    Returns
    -------
    float or ndarray, shape (J,)
        Steady-state error in U.
    """
    t, e, one_d = _ts(t, e, "e")
    window = _scalar(window, "window")
    if window < 0:
        raise ValueError(f"window must be >= 0, got {window}")
    mask = t >= t[-1] - window
    return _out(np.mean(np.abs(e[mask]), axis=0), one_d)


# ---------------------------------------------------------------------------
# Step-response metrics
# ---------------------------------------------------------------------------


def _crossing_time(t: np.ndarray, p: np.ndarray, level: float) -> np.ndarray:
    """First time each column of ``p`` (N, J) reaches ``level`` (p >= level).

    Linear interpolation between the last sample below and the first sample
    at/above the level; ``t[0]`` if already there at the first sample; NaN
    if never reached.
    """
    hit = p >= level
    found = hit.any(axis=0)
    k = np.argmax(hit, axis=0)
    res = np.full(p.shape[1], np.nan)
    cols = np.nonzero(found)[0]
    kk = k[cols]
    first = kk == 0
    res[cols[first]] = t[0]
    c = cols[~first]
    k1 = k[c]
    p0 = p[k1 - 1, c]
    p1 = p[k1, c]
    w = (level - p0) / (p1 - p0)
    res[c] = t[k1 - 1] + w * (t[k1] - t[k1 - 1])
    return res


def _progress(y: np.ndarray, y0: np.ndarray, y_final: np.ndarray):
    """Normalised progress (y − y0) / step; NaN columns for zero step."""
    step = y_final - y0
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (y - y0) / np.where(step != 0, step, np.nan)
    return p, step


def rise_time(t, y, y0, y_final, low=0.1, high=0.9):
    """Rise time of a step response from ``low`` to ``high`` fraction of the step.

    With ``step = y_final − y0`` and the normalised progress
    ``p(t) = (y(t) − y0) / step`` (so negative steps are measured in their own
    direction), the rise time is ``t_high − t_low`` where ``t_x`` is the first
    time ``p`` reaches ``x``.  Crossing times are linearly interpolated
    between the bracketing samples (``t[0]`` if the level is already reached
    at the first sample).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    y : array_like, shape (N,) or (N, J)
        Response (unit U).
    y0, y_final : float or array_like, shape (J,)
        Initial value and target of the step, U.
    low, high : float
        Fractions of the step, ``0 <= low < high`` (defaults 0.1 and 0.9).

    Returns
    -------
    float or ndarray, shape (J,)
        Rise time in s; NaN if the step is zero or ``high`` is never reached.
    """
    t, y, one_d = _ts(t, y, "y")
    j = y.shape[1]
    y0 = _per_joint(y0, j, "y0")
    y_final = _per_joint(y_final, j, "y_final")
    low = _scalar(low, "low")
    high = _scalar(high, "high")
    if not high > low:
        raise ValueError(f"need low < high, got low={low}, high={high}")
    p, _ = _progress(y, y0, y_final)
    return _out(_crossing_time(t, p, high) - _crossing_time(t, p, low), one_d)


def settling_time(t, y, y_final, band, t_start=None):
    """Settling time into an absolute band around ``y_final``.

    The time, relative to ``t_start``, after which ``|y − y_final| <= band``
    holds for all remaining samples: the time of the first sample after the
    LAST sample outside the band (see "Band held until the end" in the module
    docstring).  Only samples with ``t >= t_start`` are considered.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    y : array_like, shape (N,) or (N, J)
        Response (unit U).
    y_final : float or array_like, shape (J,)
        Target value, U.
    band : float or array_like, shape (J,)
        Absolute half-width of the band, U (>= 0).
    t_start : float, optional
        Reference time (e.g. the step instant), s.  Default ``t[0]``.

    Returns
    -------
    float or ndarray, shape (J,)
        Settling time in s: 0 if never outside the band, NaN if the last
        sample is outside (never settles) or no sample is at/after t_start.
    """
    t, y, one_d = _ts(t, y, "y")
    j = y.shape[1]
    y_final = _per_joint(y_final, j, "y_final")
    band = _band(band, j)
    t_ref = t[0] if t_start is None else _scalar(t_start, "t_start")
    return _out(_hold_time(t, np.abs(y - y_final), band, t_ref), one_d)


def settling_time_relative(t, y, y0, y_final, fraction=0.02, t_start=None):
    """Settling time into a band of ``fraction · |y_final − y0|``.

    Same as :func:`settling_time` with ``band = fraction · |step|``
    (default 2 % band).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    y : array_like, shape (N,) or (N, J)
        Response (unit U).
    y0, y_final : float or array_like, shape (J,)
        Initial value and target of the step, U.
    fraction : float
        Band as a fraction of the step size (>= 0).
    t_start : float, optional
        Reference time, s.  Default ``t[0]``.

    Returns
    -------
    float or ndarray, shape (J,)
        Settling time in s; NaN if it never settles or the step is zero.
    """
    t, y, one_d = _ts(t, y, "y")
    j = y.shape[1]
    y0 = _per_joint(y0, j, "y0")
    y_final = _per_joint(y_final, j, "y_final")
    fraction = _scalar(fraction, "fraction")
    if fraction < 0:
        raise ValueError(f"fraction must be >= 0, got {fraction}")
    step = y_final - y0
    band = fraction * np.abs(step)
    t_ref = t[0] if t_start is None else _scalar(t_start, "t_start")
    res = _hold_time(t, np.abs(y - y_final), band, t_ref)
    res[step == 0] = np.nan
    return _out(res, one_d)


def overshoot_percent(y, y0, y_final):
    """Percent overshoot of a step response.

    ``100 · max(0, (peak − y_final) · sign(step) / |step|)`` with
    ``step = y_final − y0`` and ``peak`` the extreme sample in the step's
    direction (the maximum for a positive step, the minimum for a negative
    one).

    Parameters
    ----------
    y : array_like, shape (N,) or (N, J)
        Response samples (unit U).
    y0, y_final : float or array_like, shape (J,)
        Initial value and target of the step, U.

    Returns
    -------
    float or ndarray, shape (J,)
        Overshoot in percent of the step size (>= 0); NaN for a zero step.
    """
    y, one_d = _signal(y, None, "y")
    j = y.shape[1]
    y0 = _per_joint(y0, j, "y0")
    y_final = _per_joint(y_final, j, "y_final")
    p, step = _progress(y, y0, y_final)
    # progress beyond 1 is overshoot in the step's direction
    over = 100.0 * np.maximum(0.0, np.max(p, axis=0) - 1.0)
    over[step == 0] = np.nan
    return _out(over, one_d)


def time_to_reach(t, e, band, t_start=None):
    """Time until ``|e| <= band`` is reached and held to the end, per joint.

    Same "band held until the end" definition as :func:`settling_time`,
    applied to an error signal: the time (relative to ``t_start``) of the
    first sample after the last sample with ``|e| > band``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error signal (unit U).
    band : float or array_like, shape (J,)
        Absolute band, U (>= 0).
    t_start : float, optional
        Reference time, s.  Default ``t[0]``.

    Returns
    -------
    float or ndarray, shape (J,)
        Time in s; 0 if never outside, NaN if the last sample is outside.
    """
    t, e, one_d = _ts(t, e, "e")
    band = _band(band, e.shape[1])
    t_ref = t[0] if t_start is None else _scalar(t_start, "t_start")
    return _out(_hold_time(t, np.abs(e), band, t_ref), one_d)


def time_to_reach_all(t, e, band, t_start=None):
    """Time until ALL joints are within the band and stay there.

    Like :func:`time_to_reach` but the condition is
    ``max_j |e_j| <= band`` (a scalar band; for per-joint bands the condition
    is ``max_j |e_j| / band_j <= 1``).

    Returns
    -------
    float
        Time in s relative to ``t_start`` (default ``t[0]``); NaN if the
        condition does not hold at the last sample.
    """
    t, e, _ = _ts(t, e, "e")
    band = _band(band, e.shape[1])
    t_ref = t[0] if t_start is None else _scalar(t_start, "t_start")
    dev = _normalised_max_dev(np.abs(e), band)
    return _hold_time(t, dev, np.ones(1), t_ref)[0].item()


def _normalised_max_dev(dev: np.ndarray, band: np.ndarray) -> np.ndarray:
    """max_j dev_j / band_j as an (N, 1) array (band 0 handled as 0/0 -> in)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = dev / band
    r = np.where((dev == 0) & (band == 0), 0.0, r)
    r = np.where(np.isnan(dev), np.inf, r)
    return np.max(r, axis=1, keepdims=True)


# ---------------------------------------------------------------------------
# Torque jitter / smoothness
# ---------------------------------------------------------------------------


def total_variation_rate(t, tau):
    """Total variation per unit time, ``Σ_k |τ_{k+1} − τ_k| / (t[-1] − t[0])``.

    Use on torque sampled at the full control rate (the value depends on the
    sampling rate for noisy signals).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    tau : array_like, shape (N,) or (N, J)
        Applied torque, N·m.

    Returns
    -------
    float or ndarray, shape (J,)
        Total variation rate in N·m/s; NaN for a single sample.
    """
    t, tau, one_d = _ts(t, tau, "tau")
    if t.size < 2:
        return _out(np.full(tau.shape[1], np.nan), one_d)
    tv = np.sum(np.abs(np.diff(tau, axis=0)), axis=0)
    return _out(tv / (t[-1] - t[0]), one_d)


def rms_rate(t, tau):
    """RMS of the finite-difference torque rate, ``sqrt(mean_k (Δτ_k/Δt_k)²)``.

    ``Δτ_k = τ_{k+1} − τ_k`` and ``Δt_k = t_{k+1} − t_k``; the mean is over
    the N − 1 differences (not time-weighted).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    tau : array_like, shape (N,) or (N, J)
        Applied torque, N·m.

    Returns
    -------
    float or ndarray, shape (J,)
        RMS rate in N·m/s; NaN for a single sample.
    """
    t, tau, one_d = _ts(t, tau, "tau")
    if t.size < 2:
        return _out(np.full(tau.shape[1], np.nan), one_d)
    rate = np.diff(tau, axis=0) / np.diff(t)[:, None]
    return _out(np.sqrt(np.mean(rate * rate, axis=0)), one_d)


def high_frequency_ratio(t, tau, cutoff_hz=10.0, nperseg=None):
    """Fraction of signal power above ``cutoff_hz``.

    ``R = Σ_{f_i > fc} P(f_i) / Σ_{f_i > 0} P(f_i)`` where ``P`` is the
    one-sided Welch PSD (:func:`scipy.signal.welch`, Hann window, 50 %
    overlap, per-segment mean removal) of the mean-removed signal, with
    ``fs = 1 / median(diff(t))``.  The bins are uniformly spaced, so the ratio
    of sums equals the ratio of the rectangle-rule integrals
    ``∫_{f>fc} P df / ∫_{f>0} P df``.  The samples are treated as uniformly
    spaced at ``fs`` (appropriate for control-rate data with small jitter).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    tau : array_like, shape (N,) or (N, J)
        Applied torque (any unit; the ratio is dimensionless).
    cutoff_hz : float
        Cutoff frequency fc, Hz.
    nperseg : int, optional
        Welch segment length; default ``min(N, 1024)``
        (:attr:`MetricParameters.welch_nperseg`), always clipped to N.

    Returns
    -------
    float or ndarray, shape (J,)
        Ratio in [0, 1]; 0 for a constant signal (variation at rounding
        level); NaN for fewer than 2 samples.
    """
    t, tau, one_d = _ts(t, tau, "tau")
    cutoff_hz = _scalar(cutoff_hz, "cutoff_hz")
    if t.size < 2:
        return _out(np.full(tau.shape[1], np.nan), one_d)
    f, p = _welch(t, tau, nperseg)
    total = np.sum(p[f > 0], axis=0)
    high = np.sum(p[f > cutoff_hz], axis=0)
    const = _is_constant(tau) | ~(total > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(const, 0.0, high / np.where(const, 1.0, total))
    return _out(ratio, one_d)


def highpass(t, tau, cutoff_hz=10.0, order=4):
    """The signal above ``cutoff_hz``: zero-phase Butterworth high-pass.

    :func:`scipy.signal.butter` (``order``, second-order sections) applied
    forwards and backwards (:func:`scipy.signal.sosfiltfilt`, so the
    effective magnitude response is the filter's squared), with
    ``fs = 1 / median(diff(t))`` and an odd extension of ten cut-off periods at
    both ends; the samples are treated as uniformly spaced.
    Slow torque that follows the motion (gravity, inertia along a smooth
    reference) is removed, chatter and ringing remain, so jitter measured on
    it does not grow with the motion itself.

    Returns
    -------
    ndarray, same shape as ``tau``
        Filtered torque (unit of ``tau``); all NaN when there are too few
        samples for the filter's padding or the cutoff is not below Nyquist.
    """
    t, x, one_d = _ts(t, tau, "tau")
    cutoff_hz = _scalar(cutoff_hz, "cutoff_hz")
    if not cutoff_hz > 0:
        raise ValueError(f"cutoff_hz: must be > 0, got {cutoff_hz}")
    order = int(order)
    if order < 1:
        raise ValueError(f"order: must be >= 1, got {order}")
    fs = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else math.nan
    sos = _sps.butter(order, cutoff_hz, btype="highpass", fs=fs, output="sos") if cutoff_hz < fs / 2 else None
    min_pad = 3 * (2 * len(sos) + 1) if sos is not None else 0
    if sos is None or t.size <= min_pad:
        out = np.full_like(x, np.nan)
    else:
        # Odd extension of ten cut-off periods (or the whole signal) keeps the start/end transients of a
        # signal that does not begin at rest out of the result.
        padlen = max(min_pad, min(t.size - 1, int(round(10.0 * fs / cutoff_hz))))
        out = _sps.sosfiltfilt(sos, x, axis=0, padlen=padlen)
    return out[:, 0] if one_d else out


def highpass_rms(t, tau, cutoff_hz=10.0, order=4):
    """RMS of :func:`highpass` of the torque: jitter power above the cutoff, N·m.

    ``sqrt(mean_k hp(τ)_k²)``.  A sinusoid of amplitude A well above the
    cutoff gives ``A/√2``; one well below gives about 0.

    Returns
    -------
    float or ndarray, shape (J,)
        RMS in the unit of ``tau``; NaN when :func:`highpass` is undefined.
    """
    hp = np.asarray(highpass(t, tau, cutoff_hz, order))
    hp2 = hp if hp.ndim == 2 else hp[:, None]
    return _out(np.sqrt(np.mean(hp2 * hp2, axis=0)), hp.ndim == 1)


def highpass_share(tau, hp, mask=None):
    """Share of the torque's energy above the cut-off, in the time domain: ``Σ hp_k² / Σ τ_k²``.

    ``hp`` is :func:`highpass` of ``tau``; sums over the samples where ``mask`` is True (default all). The
    signal is not detrended, so the slow torque that moves and holds the arm stays in the denominator (a
    per-segment-detrended spectrum would drop it and inflate the share).

    Returns
    -------
    float or ndarray, shape (J,)
        In [0, 1] up to the filter's ripple; NaN where ``Σ τ²`` is 0 or no sample is selected.
    """
    tau, hp = np.asarray(tau, dtype=float), np.asarray(hp, dtype=float)
    if tau.shape != hp.shape:
        raise ValueError(f"tau and hp must have the same shape, got {tau.shape} and {hp.shape}")
    sel = np.ones(tau.shape[0], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    t2 = tau[sel] if tau.ndim == 2 else tau[sel][:, None]
    h2 = hp[sel] if hp.ndim == 2 else hp[sel][:, None]
    num, den = np.sum(h2 * h2, axis=0), np.sum(t2 * t2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    return _out(share, tau.ndim == 1)


def windows_mask(t, windows):
    """Samples inside any of ``windows`` (``(start, end)`` pairs, s, half-open ``[start, end)``).

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    t = np.asarray(t, dtype=float)
    inside = np.zeros(t.shape, dtype=bool)
    for start, end in windows:
        inside |= (t >= start) & (t < end)
    return inside


def highpass_tv_rate(t, tau, cutoff_hz=10.0, order=4):
    """:func:`total_variation_rate` of :func:`highpass` of the torque, N·m/s.

    ``Σ|hp_{k+1} − hp_k| / (t[-1] − t[0])``.  A sinusoid A sin(2πft) above the
    cutoff gives ``4 A f`` (four amplitudes per period); the motion's slow
    torque contributes about nothing.
    """
    t_arr = _time(t)
    hp = np.asarray(highpass(t_arr, tau, cutoff_hz, order))
    return total_variation_rate(t_arr, hp)


def dominant_frequency(t, tau, fmin=0.5, nperseg=None, nfft=None):
    """Frequency of the largest spectral peak above ``fmin``.

    The PSD is the Welch estimate of the mean-removed signal as in
    :func:`high_frequency_ratio` (``fs = 1 / median(diff(t))``), evaluated on
    a zero-padded grid of ``nfft`` points.  Among the local maxima
    (``P[i-1] < P[i] >= P[i+1]``, interior bins only) at frequencies
    ``>= fmin`` the largest is taken, and its frequency is refined by
    fitting a parabola to ``log P`` at the peak bin and its two neighbours.
    For a pure sinusoid with at least ~3 periods per segment
    (``f ≳ 3·fs/nperseg``) the error is well below 1 % (about 0.01 % with the
    defaults); the default segment length guarantees 4 periods at ``fmin``
    when the signal is long enough.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    tau : array_like, shape (N,) or (N, J)
        Signal (any unit).
    fmin : float
        Lowest frequency considered, Hz.
    nperseg : int, optional
        Welch segment length.  Default
        ``min(N, max(1024, ceil(4 · fs / fmin)))`` (1024 =
        :attr:`MetricParameters.welch_nperseg`; i.e. 8000 samples for
        fmin = 0.5 Hz at 1 kHz), so that a segment spans 4 periods of
        ``fmin``; clipped to N.
    nfft : int, optional
        FFT length per segment (zero padding); default ``4 · nperseg``.

    Returns
    -------
    float or ndarray, shape (J,)
        Frequency in Hz; NaN for a constant signal, fewer than 2 samples, or
        when no spectral peak lies at or above ``fmin``.
    """
    t, tau, one_d = _ts(t, tau, "tau")
    fmin = _scalar(fmin, "fmin")
    j = tau.shape[1]
    if t.size < 2:
        return _out(np.full(j, np.nan), one_d)
    if nperseg is None:
        seg = MetricParameters.welch_nperseg
        if fmin > 0:
            fs = 1.0 / np.median(np.diff(t))
            seg = max(seg, int(math.ceil(4.0 * fs / fmin)))
    else:
        seg = int(nperseg)
    seg = min(t.size, seg)
    if nfft is None:
        nfft = 4 * max(seg, 2)
    f, p = _welch(t, tau, seg, nfft)
    res = np.full(j, np.nan)
    if f.size < 3:
        return _out(res, one_d)
    df = f[1] - f[0]
    mid = p[1:-1]
    is_peak = (mid > p[:-2]) & (mid >= p[2:]) & (f[1:-1, None] >= fmin)
    cand = np.where(is_peak, mid, -np.inf)
    k = np.argmax(cand, axis=0) + 1  # index into p
    has = np.isfinite(np.max(cand, axis=0)) & ~_is_constant(tau)
    cols = np.nonzero(has)[0]
    if cols.size:
        kk = k[cols]
        a, b, c = p[kk - 1, cols], p[kk, cols], p[kk + 1, cols]
        with np.errstate(divide="ignore", invalid="ignore"):
            la, lb, lc = np.log(a), np.log(b), np.log(c)
            den = la - 2.0 * lb + lc
            delta = 0.5 * (la - lc) / den
        good = (a > 0) & (c > 0) & np.isfinite(delta) & (np.abs(delta) <= 0.5)
        delta = np.where(good, delta, 0.0)
        res[cols] = f[kk] + delta * df
    return _out(res, one_d)


# ---------------------------------------------------------------------------
# Disturbance robustness
# ---------------------------------------------------------------------------


def peak_deviation(t, e, t_on, t_end=None):
    """Peak absolute deviation during/after a disturbance.

    ``max |e_k|`` over the samples with ``t_on <= t_k <= t_end``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error / deviation signal (unit U).
    t_on : float
        Disturbance onset, s.
    t_end : float, optional
        End of the evaluation window, s.  Default: end of the signal.

    Returns
    -------
    float or ndarray, shape (J,)
        Peak deviation in U; NaN if no sample lies in the window.
    """
    t, e, one_d = _ts(t, e, "e")
    t_on = _scalar(t_on, "t_on")
    t_end = t[-1] if t_end is None else _scalar(t_end, "t_end")
    mask = (t >= t_on) & (t <= t_end)
    if not mask.any():
        return _out(np.full(e.shape[1], np.nan), one_d)
    return _out(np.max(np.abs(e[mask]), axis=0), one_d)


def _recovery_window(t, t_off, timeout):
    t_off = _scalar(t_off, "t_off")
    if timeout is None:
        return t_off, None
    timeout = _scalar(timeout, "timeout")
    if timeout < 0:
        raise ValueError(f"timeout must be >= 0, got {timeout}")
    return t_off, t_off + timeout


def recovery_time(t, e, t_off, band, timeout=None):
    """Time after the disturbance ends until ``|e| <= band`` is held, per joint.

    The window is ``[t_off, t_off + timeout]`` (or ``[t_off, t[-1]]`` without
    a timeout; a window reaching past the data is clipped to the data).  The
    result is the "band held until the end" time of the window (see module
    docstring) measured from ``t_off``: the time of the first sample after
    the last sample in the window with ``|e| > band``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error / deviation signal (unit U).
    t_off : float
        Time the disturbance ends, s.
    band : float or array_like, shape (J,)
        Recovery band, U (>= 0).
    timeout : float, optional
        Length of the recovery window, s.

    Returns
    -------
    float or ndarray, shape (J,)
        Recovery time in s; 0 if already within the band for the whole
        window; NaN if not recovered within the window (last window sample
        outside the band) or no sample in the window.
    """
    t, e, one_d = _ts(t, e, "e")
    band = _band(band, e.shape[1])
    t_off, t_stop = _recovery_window(t, t_off, timeout)
    return _out(_hold_time(t, np.abs(e), band, t_off, t_stop), one_d)


def recovery_time_all(t, e, t_off, band, timeout=None):
    """Recovery time with the all-joints condition ``max_j |e_j| <= band``.

    Same window and definition as :func:`recovery_time` (for per-joint bands
    the condition is ``max_j |e_j| / band_j <= 1``).

    Returns
    -------
    float
        Recovery time in s from ``t_off``; NaN if not recovered in the window.
    """
    t, e, _ = _ts(t, e, "e")
    band = _band(band, e.shape[1])
    t_off, t_stop = _recovery_window(t, t_off, timeout)
    dev = _normalised_max_dev(np.abs(e), band)
    return _hold_time(t, dev, np.ones(1), t_off, t_stop)[0].item()


def recovered(t, e, t_off, band, timeout=None, all_joints=False):
    """Whether the signal recovered into the band within the window.

    ``True`` where :func:`recovery_time` (or :func:`recovery_time_all` with
    ``all_joints=True``) is not NaN for the same arguments.

    Returns
    -------
    bool or ndarray of bool, shape (J,)
        For 1-D ``e`` or ``all_joints=True`` a ``bool``; otherwise per joint.
    """
    if all_joints:
        return not np.isnan(recovery_time_all(t, e, t_off, band, timeout))
    r = recovery_time(t, e, t_off, band, timeout)
    if np.ndim(r) == 0:
        return not np.isnan(r)
    return ~np.isnan(r)


def peak_recovery_time(t, e, t_on, t_off, t_end, fraction):
    """Time from ``t_off`` until ``fraction`` of the peak deviation is recovered and stays so.

    With ``D(t) = max_j |e_j(t)|`` (one deviation for all joints; a 1-D ``e``
    is one joint) and ``P = max D`` over ``[t_on, t_end]``, the result is the
    "band held until the end" time (module docstring) of ``D ≤ (1 − fraction)·P``
    over ``[t_off, t_end]``, measured from ``t_off``.  The band scales with the
    push's own effect, so the measure does not depend on where a fixed band
    sits.  For ``D = P exp(−(t − t_off)/T)`` after ``t_off``: ``T ln 2`` for
    fraction 0.5, ``T ln 10`` for 0.9.

    Returns
    -------
    float
        Time in s; 0 if already recovered at ``t_off``; NaN if not recovered
        by ``t_end``, if the peak is 0, or if the window is empty.
    """
    t, e, _ = _ts(t, e, "e")
    fraction = _scalar(fraction, "fraction")
    if not 0 < fraction < 1:
        raise ValueError(f"fraction: must be in (0, 1), got {fraction}")
    t_on, t_off, t_end = (_scalar(v, n) for v, n in ((t_on, "t_on"), (t_off, "t_off"), (t_end, "t_end")))
    d = np.max(np.abs(e), axis=1, keepdims=True)
    in_window = (t >= t_on) & (t <= t_end)
    if not in_window.any():
        return math.nan
    peak = float(np.max(d[in_window]))
    if not peak > 0:
        return math.nan
    return _hold_time(t, d, np.array([(1.0 - fraction) * peak]), t_off, t_end)[0].item()


def disturbance_iae(t, e, t_on, t_end):
    """IAE over the disturbance window, ``∫_{t_on}^{t_end} |e(t)| dt``.

    Trapezoid rule on the samples inside the window; window end points that
    fall between samples are linearly interpolated (of ``|e|``), and a window
    reaching past the data is clipped to ``[t[0], t[-1]]``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    e : array_like, shape (N,) or (N, J)
        Error / deviation signal (unit U).
    t_on, t_end : float
        Window limits, s (``t_on <= t_end``).

    Returns
    -------
    float or ndarray, shape (J,)
        Integral in U·s (0 if the window does not overlap the data).
    """
    t, e, one_d = _ts(t, e, "e")
    t_on = _scalar(t_on, "t_on")
    t_end = _scalar(t_end, "t_end")
    if t_end < t_on:
        raise ValueError(f"t_end ({t_end}) must be >= t_on ({t_on})")
    return _out(_window_trapz(t, np.abs(e), t_on, t_end), one_d)


def saturation_ratio(tau, tau_max, tol=1e-9):
    """Fraction of samples at the torque limit, ``mean_k(|τ_k| >= τ_max − tol)``.

    Parameters
    ----------
    tau : array_like, shape (N,) or (N, J)
        Applied torque, N·m.
    tau_max : float or array_like, shape (J,)
        Torque limit(s), N·m (broadcast over joints).
    tol : float
        Tolerance, N·m (>= 0).

    Returns
    -------
    float or ndarray, shape (J,)
        Fraction in [0, 1].
    """
    tau, one_d = _signal(tau, None, "tau")
    tau_max = _per_joint(tau_max, tau.shape[1], "tau_max")
    tol = _scalar(tol, "tol")
    if tol < 0:
        raise ValueError(f"tol must be >= 0, got {tol}")
    return _out(np.mean(np.abs(tau) >= tau_max - tol, axis=0), one_d)


# ---------------------------------------------------------------------------
# Energy
# ---------------------------------------------------------------------------


def effort_energy(t, tau):
    """Control effort, ``∫ τ(t)² dt`` (trapezoid rule), per joint.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    tau : array_like, shape (N,) or (N, J)
        Applied torque, N·m.

    Returns
    -------
    float or ndarray, shape (J,)
        Effort in N²·m²·s.
    """
    t, tau, one_d = _ts(t, tau, "tau")
    return _out(np.trapezoid(tau * tau, t, axis=0), one_d)


def effort_energy_about(t, tau, tau_ref):
    """``∫(τ − τ_ref)² dt`` per joint, N²·m²·s (trapezoid rule).

    With ``tau_ref = g(q)``, the gravity torque of the measured pose, this is
    the effort spent beyond holding the arm up, so gravity does not dominate
    the comparison (:func:`effort_energy` is the plain ``∫τ² dt``).
    """
    t, tau, one_d = _ts(t, tau, "tau")
    _, ref, _ = _ts(t, tau_ref, "tau_ref")
    if ref.shape != tau.shape:
        raise ValueError(f"tau_ref: shape {ref.shape} does not match tau {tau.shape}")
    d = tau - ref
    return _out(np.trapezoid(d * d, t, axis=0), one_d)


def mechanical_work(t, tau, qd):
    """Absolute mechanical work, ``∫ |τ(t) · q̇(t)| dt`` (trapezoid rule), per joint.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.
    tau : array_like, shape (N,) or (N, J)
        Applied torque, N·m.
    qd : array_like, same shape as ``tau``
        Joint velocity, rad/s.

    Returns
    -------
    float or ndarray, shape (J,)
        Work in J (positive and negative power both count).
    """
    t, tau, one_d = _ts(t, tau, "tau")
    qd, one_d_qd = _signal(qd, t.size, "qd")
    if qd.shape != tau.shape or one_d != one_d_qd:
        raise ValueError(
            f"qd shape {np.shape(qd)} does not match tau shape {np.shape(tau)}"
        )
    return _out(np.trapezoid(np.abs(tau * qd), t, axis=0), one_d)


# ---------------------------------------------------------------------------
# Control-loop timing
# ---------------------------------------------------------------------------


def period_jitter(t_wall):
    """Control-loop period statistics from wall-clock tick times.

    With periods ``d = diff(t_wall)`` (s) returns a dict:

    * ``"period_median_s"``: ``median(d)``
    * ``"period_mean_s"``: ``mean(d)``
    * ``"period_std_s"``: ``std(d)`` (population, ddof=0) — the jitter
    * ``"period_max_abs_dev_s"``: ``max |d − median(d)|``

    Parameters
    ----------
    t_wall : array_like, shape (N,), N >= 2
        Wall-clock time stamps of successive loop iterations, s (need not be
        monotonic: clock steps show up as outliers).

    Returns
    -------
    dict of str -> float
    """
    tw = np.asarray(t_wall, dtype=float)
    if tw.ndim != 1:
        raise ValueError(f"t_wall must be 1-D, got shape {tw.shape}")
    if tw.size < 2:
        raise ValueError("t_wall needs at least 2 samples")
    d = np.diff(tw)
    med = float(np.median(d))
    return {
        "period_median_s": med,
        "period_mean_s": float(np.mean(d)),
        "period_std_s": float(np.std(d)),
        "period_max_abs_dev_s": float(np.max(np.abs(d - med))),
    }


def latency_stats(latencies):
    """Summary statistics of latency samples.

    Returns a dict with ``"mean"``, ``"p50"``, ``"p99"`` (linear-interpolated
    percentiles, :func:`numpy.percentile`) and ``"max"``, all in the unit of
    the input (typically s).

    Parameters
    ----------
    latencies : array_like, shape (N,), N >= 1

    Returns
    -------
    dict of str -> float
    """
    x = np.asarray(latencies, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"latencies must be 1-D, got shape {x.shape}")
    if x.size == 0:
        raise ValueError("latencies is empty")
    p50, p99 = np.percentile(x, [50.0, 99.0])
    return {
        "mean": float(np.mean(x)),
        "p50": float(p50),
        "p99": float(p99),
        "max": float(np.max(x)),
    }

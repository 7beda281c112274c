"""The report's figures (matplotlib, Agg): joint positions, efforts, push responses, the comparison chart.

Each ``fig_*`` function draws one figure of one run (or of the suite) into a
file and returns its path; :func:`write_figures` draws them all.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from panda_bench_sim.panda import JOINT_NAMES, TAU_MAX

from .analysis import RunAnalysis, SuiteAnalysis
from .tables import SHORT_JOINTS, _label, fmt


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot(ax, t: np.ndarray, y: np.ndarray, max_points: int = 2000, **kw):
    """Plot a long 1-D signal fast without hiding its chattering.

    Up to ``max_points`` samples: a plain line. Longer: per bin of samples, the
    min–max range as a filled band (so jitter shows as a band of its true
    amplitude) and the bin mean as a line.
    """
    n = t.size
    if n <= max_points:
        return ax.plot(t, y, **kw)
    bins = max_points // 2
    size = n // bins
    m = bins * size
    yb = y[:m].reshape(bins, size)
    tb = t[:m].reshape(bins, size)[:, size // 2]
    lo, hi = yb.min(axis=1), yb.max(axis=1)
    color = kw.get("color")
    ax.fill_between(tb, lo, hi, color=color, alpha=0.35, lw=0)
    return ax.plot(tb, yb.mean(axis=1), **kw)


_GRID_MARGINS = dict(left=0.07, right=0.99, bottom=0.06, top=0.92, hspace=0.12, wspace=0.18)


def _shade(ax, ra: RunAnalysis):
    for d in ra.run.disturbances:
        t_off = d.t_off if d.t_off is not None else ra.run.t[-1]
        ax.axvspan(d.t_on, max(t_off, d.t_on + 0.01), color="tab:red", alpha=0.2, lw=0)


def _title(ra: RunAnalysis) -> str:
    r = ra.run
    scenario = "" if r.scenario == "ideal" else f" — scenario {r.scenario}"
    return f"{_label(r.controller)} ({r.controller}) — task {r.task} — plant {r.plant}{scenario} — run {r.name}"


def fig_positions(ra: RunAnalysis, path: Path, dpi: float) -> Path:
    plt = _pyplot()
    r = ra.run
    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
    fig.subplots_adjust(**_GRID_MARGINS)
    for j, ax in enumerate(axes.flat[:7]):
        _plot(ax, r.t, r.q_ref[:, j], color="k", ls="--", lw=1.0, label="reference q_d")
        # r.q is the truth (ground_truth/joint_states) when the bag has it, else the measurement
        _plot(ax, r.t, r.q[:, j], color="tab:blue", lw=1.2, label="true q" if r.truth else "measured q")
        for s in ra.segments:
            ax.axvline(s.t_start, color="0.8", lw=0.6, zorder=0)
        _shade(ax, ra)
        ax.set_ylabel(f"{JOINT_NAMES[j]} (rad)")
        ax.grid(alpha=0.3)
    ax = axes.flat[7]
    err = np.linalg.norm(ra.ee_ref - ra.ee, axis=1) * 1e3
    _plot(ax, r.t, err, color="tab:purple", lw=1.0)
    _shade(ax, ra)
    ax.set_ylabel("end-effector error |p_d − p| (mm)")
    ax.grid(alpha=0.3)
    axes.flat[0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"Joint positions against the reference (cf. paper Fig. 4/7)\n{_title(ra)}", fontsize=10)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def fig_efforts(ra: RunAnalysis, path: Path, dpi: float) -> Path:
    plt = _pyplot()
    r = ra.run
    fig, axes = plt.subplots(4, 2, figsize=(12, 10))
    fig.subplots_adjust(**dict(_GRID_MARGINS, hspace=0.32))
    for ax in axes.flat[1:7]:
        ax.sharex(axes.flat[0])
    has_cmd = r.command_t.size > 1
    for j, ax in enumerate(axes.flat[:7]):
        if has_cmd:
            _plot(ax, r.command_t, r.command[:, j], color="0.6", lw=0.8, label="commanded")
        _plot(ax, r.t, r.tau[:, j], color="tab:orange", lw=0.9, label="applied τ")
        lim = TAU_MAX[j]
        if np.max(np.abs(r.tau[:, j])) > 0.8 * lim:
            for s in (-1, 1):
                ax.axhline(s * lim, color="tab:red", ls=":", lw=0.8)
        _shade(ax, ra)
        ax.set_ylabel(f"{JOINT_NAMES[j]} (N·m)")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(loc="best", fontsize=8)
    ax = axes.flat[7]
    tv = ra.metrics["jitter"]["joint"]["tv_rate_Nm_s"]
    ax.bar(SHORT_JOINTS, [tv[n] for n in JOINT_NAMES], color="tab:orange")
    ax.set_ylabel("torque total variation (N·m/s)")
    ax.set_xlabel("joint")
    ax.grid(alpha=0.3, axis="y")
    for a in axes.flat[:5]:
        a.tick_params(labelbottom=False)
    axes.flat[6].set_xlabel("time (s)")
    axes.flat[5].set_xlabel("time (s)")
    fig.suptitle(f"Applied joint efforts at the full control rate (cf. paper Fig. 5/8)\n{_title(ra)}", fontsize=10)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def fig_disturbances(ra: RunAnalysis, path: Path, dpi: float, band_rad: float, band_m: float) -> Path | None:
    dist = ra.metrics["disturbances"]
    if not dist:
        return None
    plt = _pyplot()
    r = ra.run
    n = min(len(dist), 4)
    fig, axes = plt.subplots(2, n, figsize=(max(5.5 * n, 10), 8), squeeze=False)
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.07, top=0.84, hspace=0.25, wspace=0.3)
    dev = ra.baseline_q - r.q
    ee_dev = np.linalg.norm(ra.baseline_ee - ra.ee, axis=1) * 1e3
    colors = plt.get_cmap("tab10").colors
    for k, d in enumerate(dist[:n]):
        t0 = d["t_on"] - 0.2
        t1 = d["window_end"]
        mask = (r.t >= t0) & (r.t <= t1)
        ax = axes[0][k]
        for j in range(7):
            _plot(ax, r.t[mask], dev[mask, j], color=colors[j], lw=1.0, label=JOINT_NAMES[j])
        for s in (-1, 1):
            ax.axhline(s * band_rad, color="k", ls=":", lw=0.8)
        t_off = d["t_off"] if d["t_off"] is not None else r.t[-1]
        for a in axes[:, k]:
            a.axvspan(d["t_on"], max(t_off, d["t_on"] + 0.005), color="tab:red", alpha=0.2, lw=0)
            rec = d["all"]["recovery_time_s"] if a is ax else d["ee"]["recovery_time_s"]
            if rec is not None and math.isfinite(rec):
                a.axvline(t_off + rec, color="tab:green", ls="--", lw=1.0)
            a.grid(alpha=0.3)
        ax.set_title(f"push {d['index'] + 1}: {d['force_norm_N']:.0f} N on {d['link']} at {d['t_on']:.3f} s\n"
                     f"response {fmt(d['all']['response_time_s'])} s, peak {fmt(d['all']['peak_deviation_rad'])} rad",
                     fontsize=9)
        ax.set_ylabel(f"joint deviation q_base − q (rad)\nbaseline: {ra.baseline_name}", fontsize=8)
        ax2 = axes[1][k]
        _plot(ax2, r.t[mask], ee_dev[mask], color="tab:purple", lw=1.0)
        ax2.axhline(band_m * 1e3, color="k", ls=":", lw=0.8)
        ax2.set_ylabel("end-effector deviation (mm)")
        ax2.set_xlabel("time (s)")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(f"Responses to the pushes (cf. paper Fig. 6/9)\n{_title(ra)}\n"
                 "red: force applied; dotted: recovery band; dashed green: recovered (band held from there on)",
                 fontsize=10)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def fig_comparison(suite: SuiteAnalysis, path: Path, dpi: float) -> Path | None:
    if not suite.runs:
        return None
    plt = _pyplot()
    groups = suite.by_controller(completed_only=True)
    if not groups:
        return None
    ctrls = list(groups)
    tasks = sorted({ra.run.task for ras in groups.values() for ra in ras})
    panels = [("time_to_reach_mean_s", "mean time to reach (s)", 1.0),
              ("steady_state_error_max_rad", "worst steady-state error (rad)", 1.0),
              ("rmse_rad", "tracking RMSE (rad)", 1.0),
              ("tv_rate_Nm_s", "torque total variation, all joints (N·m/s)", 1.0),
              ("hf_ratio", "torque power above cut-off, worst joint", 1.0),
              ("response_time_mean_s", "mean push response time (s)", 1.0)]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.07, top=0.93, hspace=0.25, wspace=0.28)
    width = 0.8 / max(len(tasks), 1)
    x = np.arange(len(ctrls))
    colors = plt.get_cmap("tab10").colors
    for ax, (key, label, scale) in zip(axes.flat, panels):
        for i, task in enumerate(tasks):
            vals = []
            for c in ctrls:
                v = [ra.metrics["summary"][key] for ra in groups[c] if ra.run.task == task]
                v = [float(a) for a in v if a is not None and math.isfinite(a)]
                vals.append(np.mean(v) * scale if v else np.nan)
            ax.bar(x + (i - (len(tasks) - 1) / 2) * width, vals, width, label=task, color=colors[i % 10])
        ax.set_xticks(x, [_label(c) for c in ctrls])
        ax.set_xlim(-0.5, len(ctrls) - 0.5)
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        # A spread of more than 50× (an open-loop controller that drifts) would flatten the others' bars.
        if key in ("tv_rate_Nm_s", "steady_state_error_max_rad", "rmse_rad"):
            vals_all = [ra.metrics["summary"][key] for ras in groups.values() for ra in ras]
            vals_all = [v for v in vals_all if v is not None and math.isfinite(v) and v > 0]
            if vals_all and max(vals_all) / max(min(vals_all), 1e-12) > 50:
                ax.set_yscale("log")
    axes.flat[0].legend(title="task", fontsize=8)
    fig.suptitle("Comparison across controllers (missing bars: not reached / no pushes / not recovered)",
                 fontsize=10)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def fig_intervals(st, group: tuple[str, str], path: Path, dpi: float) -> Path | None:
    """One task × scenario of a study: per controller the seeds' values (box and points) and the mean with its
    bootstrap interval, for the metrics of the comparison chart."""
    from .study_stats import FIGURE_METRICS, _value, display

    task, scen = group
    ctrls = [c for c in st.controllers if (c, task, scen) in st.values]
    if not ctrls:
        return None
    plt = _pyplot()
    by_key = {(d["controller"], d["metric"]): d for d in st.descriptions if (d["task"], d["scenario"]) == group}
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.07, top=0.9, hspace=0.25, wspace=0.28)
    x = np.arange(len(ctrls))
    for ax, (key, label) in zip(axes.flat, FIGURE_METRICS):
        samples = [[v for v in (_value(ra, key) for ra in st.values[(c, task, scen)].values()) if math.isfinite(v)]
                   for c in ctrls]
        filled = [i for i, s in enumerate(samples) if s]
        if filled:
            ax.boxplot([samples[i] for i in filled], positions=x[filled], widths=0.5, showfliers=False,
                       medianprops=dict(color="tab:orange"), boxprops=dict(color="0.5"),
                       whiskerprops=dict(color="0.5"), capprops=dict(color="0.5"))
        for i in filled:
            jitter = (np.arange(len(samples[i])) - (len(samples[i]) - 1) / 2) * min(0.3 / max(len(samples[i]), 1), 0.03)
            ax.plot(x[i] + jitter, samples[i], ".", color="0.35", ms=3)
            d = by_key.get((ctrls[i], key))
            if d is not None and math.isfinite(d["ci_low"]):
                ax.errorbar(x[i] + 0.3, d["mean"], yerr=[[d["mean"] - d["ci_low"]], [d["ci_high"] - d["mean"]]],
                            fmt="o", color="tab:blue", ms=4, capsize=3)
        ax.set_xticks(x, [display(c) for c in ctrls], fontsize=8)
        ax.set_xlim(-0.5, len(ctrls) - 0.5)
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        positive = [v for s in samples for v in s if v > 0]
        if positive and len(positive) == sum(len(s) for s in samples) and max(positive) / min(positive) > 50:
            ax.set_yscale("log")
    seeds = st.seeds[group]
    fig.suptitle(f"Task {task}, scenario {scen}: {len(seeds)} seed(s) per controller — box: quartiles of the seeds "
                 f"(dots), orange: median; blue: mean with its {st.settings.confidence:.0%} bootstrap interval",
                 fontsize=10)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def write_figures(suite: SuiteAnalysis, fig_dir: Path) -> dict:
    """All figures; returns {"comparison": Path|None, "intervals": {(task, scenario): Path},
    id(run analysis): {"positions", "efforts", "disturbances"}} — the per-run figures for
    :func:`.study_stats.figure_runs` only (one seed of each controller, task and scenario in a study)."""
    from .study_stats import figure_runs, study_stats

    fig_dir.mkdir(parents=True, exist_ok=True)
    dpi = suite.params.figure_dpi
    mp = suite.params.metrics
    out: dict = {"comparison": fig_comparison(suite, fig_dir / "comparison.png", dpi), "intervals": {}}
    st = study_stats(suite)
    if st.repeated:
        for task, scen in st.groups:
            out["intervals"][(task, scen)] = fig_intervals(st, (task, scen), fig_dir / _safe(f"intervals_{task}_{scen}.png"), dpi)
    used: set[str] = set()
    for ra in figure_runs(suite):
        stem = _safe(ra.name)
        k = 2
        while stem in used:
            stem = f"{_safe(ra.name)}_{k}"
            k += 1
        used.add(stem)
        out[id(ra)] = {
            "positions": fig_positions(ra, fig_dir / f"{stem}_positions.png", dpi),
            "efforts": fig_efforts(ra, fig_dir / f"{stem}_efforts.png", dpi),
            "disturbances": fig_disturbances(ra, fig_dir / f"{stem}_disturbances.png", dpi,
                                             mp.recovery_band_rad, mp.ee_band_m),
        }
    return out


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "run"

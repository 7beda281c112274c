"""The report's figures (matplotlib, Agg): joint positions, efforts, push responses, the arm around each push,
the comparison chart.

Each ``fig_*`` function draws one figure of one run (or of the suite) and saves it with :func:`save` as SVG
(embedded in report.html) and PNG (``figure_dpi``, at least 200), the suite's also as PDF (for a paper),
returning the paths.
Conventions shared by every figure: constrained layout (no clipped labels), legends outside the axes, goal
switches as green dash-dotted lines (never the grid's grey), pushes as red bands, log axes where the values
span decades, and every failed run, unrecovered push or single-sample value marked on the figure itself.
"""
from __future__ import annotations

import math
from concurrent.futures import Executor
from pathlib import Path

import numpy as np

from panda_bench_sim.contract.panda import JOINT_NAMES, TAU_MAX

from .analysis import (
    RunAnalysis,
    SuiteAnalysis,
    reanalyze,
    release_memory,
    report_pool,
    report_workers,
    run_kinematics,
    run_urdf,
    saved_analysis,
)
from .study_stats import FIGURE_METRICS, FigureChoice, display, figure_choice, metric_value, study_stats
from .table_format import SHORT_JOINTS, display_label, fmt

FORMATS = ("svg", "pdf", "png")  # the suite's figures, in this order in what save() returns
# A run's own figures: SVG (in the page) and PNG (in the Markdown). No PDF: it is a quarter of their drawing time,
# and a study draws several runs; the comparison and interval figures (the ones a paper takes) keep it.
RUN_FORMATS = ("svg", "png")
MIN_PNG_DPI = 200
# The resolution of the rasterised parts of a vector figure (the min–max bands of long signals, see _plot)
RASTER_DPI = 150
GOAL_STYLE = dict(color="tab:green", ls="-.", lw=0.9, alpha=0.9)
PUSH_COLOR = "tab:red"
FAIL_COLOR = "#c00000"
# Samples per plotted line: more than a panel has pixels across, so nothing visible is lost, and few enough
# that three formats of ~30 figures render in reasonable time (longer signals become min-max bands).
MAX_POINTS = 1200


def _pyplot():
    import matplotlib  # lazy: matplotlib loads only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib loads only when figures are drawn

    plt.rcParams.update({"svg.fonttype": "none", "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9,
                         "legend.fontsize": 8, "xtick.labelsize": 8, "ytick.labelsize": 8,
                         "pdf.compression": 6, "path.simplify": True,
                         "svg.hashsalt": "panda-bench"})  # the same ids every time: the same data, the same file
    return plt


def save(fig, stem: Path, dpi: float, formats: tuple[str, ...] = FORMATS) -> tuple[Path, ...]:
    """Write ``stem``.svg/.pdf/.png (those of ``formats``; PNG at ≥ 200 dpi); returns the paths in the order of
    :data:`FORMATS`, SVG first. No timestamps inside, so the same data give the same files."""
    plt = _pyplot()
    png, svg, pdf = (stem.parent / f"{stem.name}.{ext}" for ext in ("png", "svg", "pdf"))
    # The PNG first: its draw solves the constrained layout, which is then frozen so that the vector formats
    # do not solve it again (three renders per figure, not four). zlib level 1: a tenth of the encoding time.
    fig.savefig(png, dpi=max(dpi, MIN_PNG_DPI), pil_kwargs={"compress_level": 1})
    fig.set_layout_engine("none")
    fig.savefig(svg, metadata={"Date": None}, dpi=RASTER_DPI)
    if "pdf" in formats:
        fig.savefig(pdf, metadata={"CreationDate": None, "ModDate": None}, dpi=RASTER_DPI)
    plt.close(fig)
    return tuple(path for ext, path in (("svg", svg), ("pdf", pdf), ("png", png)) if ext in formats)


def _plot(ax, t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS, band: bool = True, **kw):
    """Plot a long 1-D signal fast without hiding its chattering.

    Up to ``max_points`` samples: a plain line. Longer: per bin of samples, the min–max range as a filled band
    (so jitter shows as a band of its true amplitude; ``band=False`` leaves it out) and the bin mean as a line.
    """
    n = t.size
    if n <= max_points:
        return ax.plot(t, y, **kw)
    bins = max_points // 2
    size = n // bins
    m = bins * size
    yb = y[:m].reshape(bins, size)
    tb = t[:m].reshape(bins, size)[:, size // 2]
    if band:
        ax.fill_between(tb, yb.min(axis=1), yb.max(axis=1), color=kw.get("color"), alpha=0.35, lw=0, rasterized=True,
                        zorder=kw.get("zorder", 2) - 0.1)
    return ax.plot(tb, yb.mean(axis=1), **kw)


def _spans_decades(values, factor: float = 30.0) -> bool:
    v = np.asarray([x for x in np.ravel(values) if x is not None and np.isfinite(x) and x > 0], dtype=float)
    return v.size >= 2 and v.max() / v.min() > factor


def _log_floor(ax, values, decades: float = 5.0):
    """A log axis shows at most ``decades`` below the peak: round-off (1e-10 mm) is not a deviation."""
    peak = float(np.nanmax(values))
    if peak > 0:
        ax.set_ylim(bottom=max(ax.get_ylim()[0], peak * 10.0 ** -decades))


def _shade(ax, ra: RunAnalysis):
    for d in ra.run.disturbances:
        t_off = d.t_off if d.t_off is not None else ra.run.t[-1]
        ax.axvspan(d.t_on, max(t_off, d.t_on + 0.01), color=PUSH_COLOR, alpha=0.2, lw=0)


def _goal_lines(ax, ra: RunAnalysis):
    for s in ra.segments[1:]:
        ax.axvline(s.t_start, **GOAL_STYLE, zorder=1)


def _failure(ra: RunAnalysis) -> tuple[float, str] | None:
    """(time, reason) when the run did not complete: the figure marks where its data end and why."""
    if ra.metrics["status"] == "completed":
        return None
    return float(ra.run.t[-1]) if ra.run.t.size else 0.0, ra.metrics.get("reason") or ra.metrics["status"]


def _mark_failure(axes, ra: RunAnalysis):
    fail = _failure(ra)
    if fail is None:
        return
    for ax in axes:
        ax.axvline(fail[0], color=FAIL_COLOR, lw=1.6, zorder=5)
        ax.text(fail[0], 0.98, " failed", transform=ax.get_xaxis_transform(), color=FAIL_COLOR, va="top",
                ha="right", fontsize=8, fontweight="bold")


def _title(ra: RunAnalysis) -> str:
    r = ra.run
    scenario = "" if r.scenario == "ideal" else f" — scenario {r.scenario}"
    return f"{display_label(r.controller)} ({r.controller}) — task {r.task} — plant {r.plant}{scenario} — run {r.name}"


def _suptitle(fig, what: str, ra: RunAnalysis, extra: str = ""):
    fail = _failure(ra)
    text = f"{what}\n{_title(ra)}" + (f"\n{extra}" if extra else "")
    if fail is not None:
        text = f"RUN FAILED at t = {fail[0]:.3f} s: {fail[1]}\n" + text
    fig.suptitle(text, fontsize=10, color=FAIL_COLOR if fail else "black")


def fig_positions(ra: RunAnalysis, stem: Path, dpi: float) -> tuple[Path, ...]:
    plt = _pyplot()
    r = ra.run
    fig, axes = plt.subplots(4, 2, figsize=(11, 9), sharex=True, layout="constrained")
    for j, ax in enumerate(axes.flat[:7]):
        _plot(ax, r.t, r.q_ref[:, j], color="k", ls="--", lw=1.0, zorder=3)
        _plot(ax, r.t, r.q[:, j], color="tab:blue", lw=1.2, zorder=2)
        _goal_lines(ax, ra)
        _shade(ax, ra)
        ax.set_ylabel(f"{JOINT_NAMES[j]} (rad)")
        ax.grid(alpha=0.3)
    ax = axes.flat[7]
    err = np.linalg.norm(ra.ee_ref - ra.ee, axis=1) * 1e3
    _plot(ax, r.t, err, color="tab:purple", lw=1.0)
    _goal_lines(ax, ra)
    _shade(ax, ra)
    if _spans_decades(err[err > 0], 100.0):
        ax.set_yscale("log")
        _log_floor(ax, err)
    ax.set_ylabel("end-effector error ‖p_d − p‖ (mm)")
    ax.grid(alpha=0.3)
    _mark_failure(axes.flat, ra)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    handles = [plt.Line2D([], [], color="k", ls="--", lw=1.0), plt.Line2D([], [], color="tab:blue", lw=1.2),
               plt.Line2D([], [], **GOAL_STYLE), plt.Rectangle((0, 0), 1, 1, color=PUSH_COLOR, alpha=0.2)]
    # r.q is the truth (ground_truth/joint_states) when the bag has it, else the measurement
    fig.legend(handles, ["reference q_d", "true q" if r.truth else "measured q", "goal switch", "push"],
               loc="outside lower center", ncols=4)
    _suptitle(fig, "Joint positions against the reference (cf. paper Fig. 4/7)", ra)
    return save(fig, stem, dpi, RUN_FORMATS)


def fig_efforts(ra: RunAnalysis, stem: Path, dpi: float) -> tuple[Path, ...]:
    plt = _pyplot()
    r = ra.run
    fig, axes = plt.subplots(4, 2, figsize=(11, 9), layout="constrained")
    for ax in axes.flat[1:7]:
        ax.sharex(axes.flat[0])
    has_cmd = r.command_t.size > 1
    limits = False
    for j, ax in enumerate(axes.flat[:7]):
        _plot(ax, r.t, r.tau[:, j], color="tab:orange", lw=2.6, zorder=2)
        if has_cmd:  # thin and on top: visible wherever the plant's limits made it differ from the applied torque
            _plot(ax, r.command_t, r.command[:, j], band=False, color="k", lw=0.6, zorder=4)
        lim = TAU_MAX[j]
        if np.max(np.abs(r.tau[:, j])) > 0.8 * lim:
            limits = True
            for s in (-1, 1):
                ax.axhline(s * lim, color=FAIL_COLOR, ls=":", lw=0.9)
        _goal_lines(ax, ra)
        _shade(ax, ra)
        ax.set_ylabel(f"{JOINT_NAMES[j]} (N·m)")
        ax.grid(alpha=0.3)
    _mark_failure(axes.flat[:7], ra)
    ax = axes.flat[7]
    tv = ra.metrics["jitter"]["joint"]["tv_rate_Nm_s"]
    vals = [tv[n] for n in JOINT_NAMES]
    ax.bar(SHORT_JOINTS, [v if v is not None else np.nan for v in vals], color="tab:orange")
    if _spans_decades(vals):
        ax.set_yscale("log")
    ax.set_ylabel("torque total variation (N·m/s)")
    ax.set_xlabel("joint")
    ax.grid(alpha=0.3, axis="y")
    for a in axes.flat[:5]:
        a.tick_params(labelbottom=False)
    axes.flat[6].set_xlabel("time (s)")
    axes.flat[5].set_xlabel("time (s)")
    handles = [plt.Line2D([], [], color="tab:orange", lw=2.6), plt.Line2D([], [], color="k", lw=0.6),
               plt.Line2D([], [], **GOAL_STYLE), plt.Rectangle((0, 0), 1, 1, color=PUSH_COLOR, alpha=0.2)]
    labels = ["applied τ (band: range)", "commanded" if has_cmd else "commanded (not recorded)", "goal switch", "push"]
    if limits:
        handles.append(plt.Line2D([], [], color=FAIL_COLOR, ls=":", lw=0.9))
        labels.append("τ_max")
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels))
    _suptitle(fig, "Applied joint efforts at the full control rate (cf. paper Fig. 5/8)", ra)
    return save(fig, stem, dpi, RUN_FORMATS)


def fig_disturbances(ra: RunAnalysis, stem: Path, dpi: float, band_rad: float, band_m: float,
                     warning: str = "") -> tuple[Path, ...] | None:
    dist = ra.metrics["disturbances"]
    if not dist:
        return None
    plt = _pyplot()
    r = ra.run
    n = min(len(dist), 4)
    fig, axes = plt.subplots(2, n, figsize=(max(4.2 * n, 8.5), 6.5), squeeze=False, layout="constrained")
    dev = ra.baseline_q - r.q
    ee_dev = np.linalg.norm(ra.baseline_ee - ra.ee, axis=1) * 1e3
    colors = plt.get_cmap("tab10").colors
    for k, d in enumerate(dist[:n]):
        t0 = d["t_on"] - 0.2
        t1 = d["window_end"]
        mask = (r.t >= t0) & (r.t <= t1)
        ax, ax2 = axes[0][k], axes[1][k]
        for j in range(7):
            _plot(ax, r.t[mask], dev[mask, j], color=colors[j], lw=1.0)
        for s in (-1, 1):
            ax.axhline(s * band_rad, color="k", ls=":", lw=0.8)
        _plot(ax2, r.t[mask], ee_dev[mask], color="tab:purple", lw=1.0)
        ax2.axhline(band_m * 1e3, color="k", ls=":", lw=0.8)
        if _spans_decades(ee_dev[mask][ee_dev[mask] > 0], 100.0):
            ax2.set_yscale("log")
            _log_floor(ax2, ee_dev[mask])
        t_off = d["t_off"] if d["t_off"] is not None else r.t[-1]
        for a, scope in ((ax, "all"), (ax2, "ee")):
            a.axvspan(d["t_on"], max(t_off, d["t_on"] + 0.005), color=PUSH_COLOR, alpha=0.2, lw=0)
            rec = d[scope]["recovery_time_s"]
            if rec is not None and math.isfinite(rec):
                a.axvline(t_off + rec, color="tab:green", ls="--", lw=1.0)
            else:
                a.text(0.98, 0.96, f"not recovered within {fmt(t1 - t_off)} s", transform=a.transAxes, ha="right",
                       va="top", color=FAIL_COLOR, fontsize=8, fontweight="bold",
                       bbox=dict(facecolor="white", edgecolor=FAIL_COLOR, alpha=0.85, pad=2))
            a.grid(alpha=0.3)
        _mark_failure([ax, ax2], ra)
        before = np.abs(dev[(r.t >= d["t_on"] - 0.05) & (r.t <= d["t_on"])])
        if before.size and before.max() > band_rad:  # e.g. a previous push was never recovered
            ax.text(0.02, 0.04, f"already {before.max():.2g} rad off the undisturbed\nmotion when pushed: not a "
                    "recovery\nfrom this push alone", transform=ax.transAxes, ha="left", va="bottom",
                    color=FAIL_COLOR, fontsize=8, fontweight="bold",
                    bbox=dict(facecolor="white", edgecolor=FAIL_COLOR, alpha=0.85, pad=2))
        ax.set_title(f"push {d['index'] + 1}: {d['force_norm_N']:.0f} N on {d['link']} at {d['t_on']:.3f} s\n"
                     f"response {fmt(d['all']['response_time_s'])} s, peak {fmt(d['all']['peak_deviation_rad'])} rad")
        ax2.set_xlabel("time (s)")
    axes[0][0].set_ylabel(f"joint deviation q_base − q (rad)\nbaseline: {ra.baseline_name}")
    axes[1][0].set_ylabel("end-effector deviation (mm)")
    handles = [plt.Line2D([], [], color=colors[j], lw=1.0) for j in range(7)]
    handles += [plt.Rectangle((0, 0), 1, 1, color=PUSH_COLOR, alpha=0.2), plt.Line2D([], [], color="k", ls=":"),
                plt.Line2D([], [], color="tab:green", ls="--")]
    labels = list(JOINT_NAMES) + ["force applied", "recovery band", "recovered (band held from here)"]
    fig.legend(handles, labels, loc="outside lower center", ncols=5)
    _suptitle(fig, "Responses to the pushes (cf. paper Fig. 6/9)", ra)
    if warning:
        fig.text(0.5, 0.5, warning, ha="center", va="center", color=FAIL_COLOR, fontsize=11, fontweight="bold",
                 bbox=dict(facecolor="white", edgecolor=FAIL_COLOR, alpha=0.9), wrap=True)
    return save(fig, stem, dpi, RUN_FORMATS)


def _view_axis(force) -> np.ndarray:
    """Horizontal unit vector of the side view: along the push's horizontal part (x when it has none)."""
    h = np.array([force[0], force[1], 0.0])
    return h / np.linalg.norm(h) if np.linalg.norm(h) > 1e-9 else np.array([1.0, 0.0, 0.0])


def fig_motion(ra: RunAnalysis, stem: Path, dpi: float) -> tuple[Path, ...] | None:
    """The arm around each push, one strip per push: side views before, at the onset, at the end of the force,
    half way to recovery and at recovery (or the window's end), side by side, the undisturbed motion as a grey
    ghost and the force as a red arrow on the pushed link's CoM."""
    dist = ra.metrics["disturbances"]
    if not dist:
        return None
    plt = _pyplot()
    r = ra.run
    urdf, _ = run_urdf(r)
    kin = run_kinematics(urdf)
    chain = [link for link in kin.link_names if link.startswith("panda_link")]
    n = min(len(dist), 4)
    fig, axes = plt.subplots(n, 1, figsize=(11, 3.3 * n + 0.9), squeeze=False, layout="constrained")
    for k, d in enumerate(dist[:n]):
        ax = axes[k][0]
        t_off = d["t_off"] if d["t_off"] is not None else float(r.t[-1])
        rec = d["all"]["recovery_time_s"]
        recovered = rec is not None and math.isfinite(rec)
        t_end = t_off + rec if recovered else d["window_end"]
        times = [d["t_on"] - 0.2, d["t_on"], t_off, t_off + (t_end - t_off) / 2, t_end]
        names = ["before", "push starts", "push ends", "recovering", "recovered" if recovered else "NOT recovered"]
        idx = np.clip(np.searchsorted(r.t, times), 0, r.t.size - 1)
        u = _view_axis(d["force_N"])
        frames = kin.link_frames_many(r.q[idx])
        ghost = kin.link_frames_many(ra.baseline_q[idx])
        arm = np.stack([frames[link][:, :3, 3] for link in chain], axis=1)     # (5, links, 3)
        base = np.stack([ghost[link][:, :3, 3] for link in chain], axis=1)
        ah, av = arm @ u, arm[..., 2]
        bh, bv = base @ u, base[..., 2]
        lo = min(ah.min(), bh.min()) - 0.1
        step = max(ah.max(), bh.max()) + 0.1 - lo + 0.15  # snapshots side by side, one arm's width apart
        f = np.asarray(d["force_N"], dtype=float)
        fh, fv = f @ u, f[2]
        scale = 0.3 / max(np.hypot(fh, fv), 1e-9)
        com = kin.com_positions_many(r.q[idx], d["link"])
        for c in range(len(times)):
            off = c * step - lo
            ax.plot(bh[c] + off, bv[c], "-o", color="0.72", lw=3.5, ms=3, zorder=1)
            ax.plot(ah[c] + off, av[c], "-o", color="tab:blue", lw=2, ms=3, zorder=2)
            if d["t_on"] <= r.t[idx[c]] < t_off or c == 1:
                ch, cv = com[c] @ u + off, com[c, 2]
                ax.annotate("", xy=(ch, cv), xytext=(ch - fh * scale, cv - fv * scale),
                            arrowprops=dict(arrowstyle="-|>", color=PUSH_COLOR, lw=2), zorder=3)
            ee_mm = float(np.linalg.norm(arm[c, -1] - base[c, -1]) * 1e3)
            bad = c == len(times) - 1 and not recovered
            ax.text(c * step + (step - 0.15) / 2, -0.04, f"{names[c]}\nt = {r.t[idx[c]]:.2f} s\nEE {ee_mm:.0f} mm off",
                    ha="center", va="top", fontsize=8,
                    color=FAIL_COLOR if bad else "black", fontweight="bold" if bad else "normal")
        ax.set_xlim(-0.05, len(times) * step - 0.1)
        ax.set_ylim(-0.32, max(av.max(), bv.max()) + 0.12)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_ylabel("height z (m)")
        ax.set_title(f"push {d['index'] + 1}: {d['force_norm_N']:.0f} N on {d['link']} at {d['t_on']:.2f} s "
                     f"(side view in the vertical plane of the push)", loc="left")
        ax.grid(alpha=0.3)
    handles = [plt.Line2D([], [], color="tab:blue", lw=2, marker="o", ms=3),
               plt.Line2D([], [], color="0.72", lw=3.5, marker="o", ms=3),
               plt.Line2D([], [], color=PUSH_COLOR, lw=2)]
    fig.legend(handles, ["pushed arm (link origins)", f"undisturbed ({ra.baseline_name})", "push force"],
               loc="outside lower center", ncols=3)
    _suptitle(fig, "The arm around each push", ra)
    return save(fig, stem, dpi, RUN_FORMATS)


# Comparison panels: metric key, axis label, and how many samples a value rests on (shown when partial).
_PANELS = [("time_to_reach_mean_s", "mean time to reach (s)", ("moves_reached", "moves")),
           ("steady_state_error_max_rad", "worst steady-state error (rad)", None),
           ("rmse_rad", "tracking RMSE (rad)", None),
           ("tv_rate_Nm_s", "torque total variation, all joints (N·m/s)", None),
           ("hf_ratio", "torque power above cut-off, worst joint", None),
           ("response_time_mean_s", "mean push response time (s)", ("pushes_recovered", "pushes"))]


def fig_comparison(suite: SuiteAnalysis, stem: Path, dpi: float) -> tuple[Path, ...] | None:
    if not suite.runs:
        return None
    plt = _pyplot()
    groups = suite.by_controller(completed_only=True)
    if not groups:
        return None
    ctrls = list(groups)
    tasks = sorted({ra.run.task for ras in groups.values() for ra in ras})
    failed = {(f["controller"], f["task"]) for f in suite.failed}
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), layout="constrained")
    width = 0.8 / max(len(tasks), 1)
    x = np.arange(len(ctrls))
    colors = plt.get_cmap("tab10").colors
    for ax, (key, label, counts) in zip(axes.flat, _PANELS):
        cells = []
        for i, task in enumerate(tasks):
            vals, notes = [], []
            for c in ctrls:
                ras = [ra for ra in groups[c] if ra.run.task == task]
                v = [float(ra.metrics["summary"][key]) for ra in ras if ra.metrics["summary"][key] is not None
                     and math.isfinite(ra.metrics["summary"][key])]
                vals.append(np.mean(v) if v else np.nan)
                # note: "n/m" when the value rests on part of the moves/pushes; None: no value is expected
                # (a task without pushes), so a missing bar needs no mark.
                note = ""
                if counts and ras:
                    got = sum(int(ra.metrics["summary"][counts[0]]) for ra in ras)
                    of = sum(int(ra.metrics["summary"][counts[1]]) for ra in ras)
                    note = None if of == 0 else f"{got}/{of}" if got < of else ""
                if not ras:
                    note = "failed" if (c, task) in failed else None
                notes.append(note)
            pos = x + (i - (len(tasks) - 1) / 2) * width
            bars = ax.bar(pos, vals, width, label=task, color=colors[i % 10])
            cells.append((pos, vals, notes, bars))
        if _spans_decades([v for _, vals, _, _ in cells for v in vals]):
            ax.set_yscale("log")
        for pos, vals, notes, bars in cells:
            for p, v, note, bar in zip(pos, vals, notes, bars):
                if not np.isfinite(v) and note is not None:
                    # No bar: say so at the axis (a missing bar must not read as zero).
                    ax.plot(p, 0, marker="x", color=FAIL_COLOR, ms=7, mew=2, transform=ax.get_xaxis_transform(),
                            clip_on=False)
                    if note:
                        ax.text(p, 0.03, note, rotation=90, ha="center", va="bottom", color=FAIL_COLOR, fontsize=7,
                                transform=ax.get_xaxis_transform())
                elif note:  # the value rests on part of the samples only
                    bar.set_hatch("///")
                    bar.set_edgecolor("k")
                    ax.annotate(note, (p, v), xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                                fontsize=7, color=FAIL_COLOR, fontweight="bold")
        ax.set_xticks(x, [display_label(c) for c in ctrls])
        ax.set_xlim(-0.5, len(ctrls) - 0.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
        ax.margins(y=0.12)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colors[i % 10]) for i in range(len(tasks))]
    handles += [plt.Rectangle((0, 0), 1, 1, facecolor="white", edgecolor="k", hatch="///"),
                plt.Line2D([], [], color=FAIL_COLOR, marker="x", ls="", ms=7, mew=2)]
    labels = [f"task {t}" for t in tasks] + ["n/m: rests on n of m moves/pushes", "no value (not reached / failed)"]
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels))
    fig.suptitle("Comparison across controllers (completed runs; means over each controller's runs of a task)",
                 fontsize=10)
    return save(fig, stem, dpi)


def fig_intervals(st, group: tuple[str, str], stem: Path, dpi: float) -> tuple[Path, ...] | None:
    """One task × scenario of a study: per controller the seeds' values (box and points) and the mean with its
    bootstrap interval, for the metrics of the comparison chart."""
    task, scen = group
    ctrls = [c for c in st.controllers if (c, task, scen) in st.values]
    if not ctrls:
        return None
    plt = _pyplot()
    by_key = {(d["controller"], d["metric"]): d for d in st.descriptions if (d["task"], d["scenario"]) == group}
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), layout="constrained")
    x = np.arange(len(ctrls))
    for ax, (key, label) in zip(axes.flat, FIGURE_METRICS):
        samples = [[v for v in (metric_value(ra, key) for ra in st.values[(c, task, scen)].values())
                    if math.isfinite(v)]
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
        for i, smp in enumerate(samples):  # no value at all, or one seed only: say so on the figure
            if not smp:
                ax.plot(x[i], 0, marker="x", color=FAIL_COLOR, ms=7, mew=2, transform=ax.get_xaxis_transform(),
                        clip_on=False)
            elif len(smp) == 1:
                ax.annotate("n=1", (x[i], smp[0]), xytext=(0, 4), textcoords="offset points", ha="center",
                            fontsize=7, color=FAIL_COLOR, fontweight="bold")
        ax.set_xticks(x, [display(c) for c in ctrls])
        ax.set_xlim(-0.5, len(ctrls) - 0.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
        positive = [v for s in samples for v in s if v > 0]
        if positive and len(positive) == sum(len(s) for s in samples) and max(positive) / min(positive) > 30:
            ax.set_yscale("log")
    seeds = st.seeds[group]
    handles = [plt.Line2D([], [], color="0.5"), plt.Line2D([], [], color="tab:orange"),
               plt.Line2D([], [], color="0.35", marker=".", ls=""),
               plt.Line2D([], [], color="tab:blue", marker="o", ms=4),
               plt.Line2D([], [], color=FAIL_COLOR, marker="x", ls="", ms=7, mew=2)]
    fig.legend(handles, ["quartiles of the seeds", "median", "one seed", f"mean, {st.settings.confidence:.0%} "
                         "bootstrap interval", "no value"], loc="outside lower center", ncols=5)
    fig.suptitle(f"Task {task}, scenario {scen}: {len(seeds)} seed(s) per controller", fontsize=10)
    return save(fig, stem, dpi)


def _push_warning(ra: RunAnalysis, by_name: dict[str, RunAnalysis]) -> str:
    """A warning for a push figure whose comparison is not meaningful: this run or its baseline failed."""
    problems = []
    fail = _failure(ra)
    if fail is not None and any(d["t_on"] <= fail[0] for d in ra.metrics["disturbances"]):
        problems.append(f"this run failed at t = {fail[0]:.2f} s")
    base = by_name.get(ra.baseline_name)
    if base is not None and _failure(base) is not None:
        problems.append(f"its baseline {base.name} failed at t = {_failure(base)[0]:.2f} s")
    if not problems:
        return ""
    return "WARNING: " + " and ".join(problems) + " — these deviations compare a falling arm, not a recovery"


#: A run's own figures, the longest to draw first: a pool takes its jobs in this order, so that its processes end
#: at about the same time, with the short ones left for the report's process (:func:`_steal`).
RUN_FIGURES = ("disturbances", "positions", "efforts", "motion")


def _run_figure(kind: str, ra: RunAnalysis, stem: Path, dpi: float, band_rad: float, band_m: float,
                warning: str) -> tuple[Path, ...] | None:
    """One of a run's figures (:data:`RUN_FIGURES`), saved as ``<stem>_<kind>``."""
    path = stem.parent / f"{stem.name}_{kind}"
    if kind == "disturbances":
        return fig_disturbances(ra, path, dpi, band_rad, band_m, warning)
    return {"positions": fig_positions, "efforts": fig_efforts, "motion": fig_motion}[kind](ra, path, dpi)


def _run_figures(job) -> dict:
    """The figures ``kinds`` (of :data:`RUN_FIGURES`) of one run (a worker process's job: picklable in and out).
    A run analysed without its samples (:meth:`RunAnalysis.without_samples`) comes as the path of its whole
    analysis its job saved (:func:`.analysis.saved_analysis`), or as (bag, baseline bag, parameters) and is
    analysed again here, from its bags."""
    ra, stem, dpi, band_rad, band_m, warning, kinds = job
    if isinstance(ra, Path):
        ra = saved_analysis(ra)
    elif not isinstance(ra, RunAnalysis):
        ra = reanalyze(*ra)
    out = {kind: _run_figure(kind, ra, stem, dpi, band_rad, band_m, warning) for kind in kinds}
    del ra
    release_memory()
    return out


#: Processes for the per-run figures (the same rule as the runs' analysis).
figure_workers = report_workers


def write_figures(suite: SuiteAnalysis, fig_dir: Path, choice: FigureChoice | None = None,
                  pool: Executor | None = None, meanwhile=None) -> dict:
    """All figures; returns {"comparison": paths|None, "intervals": {(task, scenario): paths},
    id(run analysis): {"positions", "efforts", "disturbances", "motion"}}, each a tuple of paths (SVG, PDF, PNG)
    or None — the per-run figures for ``choice``'s runs only (default :func:`.study_stats.figure_choice`'s
    auto). The per-run figures are drawn on ``pool`` (default: a pool of :func:`figure_workers` processes)
    while this process draws the suite's, then calls ``meanwhile()`` (when given) before it waits for them."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    dpi = suite.params.figure_dpi
    runs = (choice or figure_choice(suite)).runs
    jobs, whose = _figure_jobs(suite, runs, fig_dir)
    own = None
    if pool is None and jobs:
        pool = own = report_pool(figure_workers(len(jobs)))
    try:
        pending = [pool.submit(_run_figures, job) for job in jobs] if pool is not None else None
        out: dict = {"comparison": fig_comparison(suite, fig_dir / "comparison", dpi), "intervals": {}}
        st = study_stats(suite)
        if st.repeated:
            for task, scen in st.groups:
                out["intervals"][(task, scen)] = fig_intervals(st, (task, scen),
                                                               fig_dir / _safe(f"intervals_{task}_{scen}"), dpi)
        if meanwhile is not None:
            meanwhile()
        drawn = _steal(pending, jobs) if pending is not None else map(_run_figures, jobs)
        for i, figs in zip(whose, drawn):
            out.setdefault(id(runs[i]), {}).update(figs)
    finally:
        if own is not None:
            own.shutdown()
    return out


def _figure_jobs(suite: SuiteAnalysis, runs: list[RunAnalysis], fig_dir: Path) -> tuple[list, list[int]]:
    """The jobs of :func:`_run_figures` for ``runs``' own figures, and the index in ``runs`` of each job's run.

    A job per figure where the run's analysis comes cheap (its saved copy, or in memory), so that the processes
    share a study's figures evenly, every run's longest figure first (:data:`RUN_FIGURES`); one job for the four
    where it would have to be analysed again from its bags."""
    dpi, mp = suite.params.figure_dpi, suite.params.metrics
    by_name = {ra.name: ra for ra in suite.runs}
    used: set[str] = set()
    parts = []  # (rank in RUN_FIGURES, index in runs, job)
    for i, ra in enumerate(runs):
        stem = _safe(ra.name)
        k = 2
        while stem in used:
            stem = f"{_safe(ra.name)}_{k}"
            k += 1
        used.add(stem)
        what = ra if not ra.run.lean else ra.saved if ra.saved is not None and ra.saved.is_file() else (
            ra.run.path, ra.baseline_path, suite.params)
        job = (what, fig_dir / stem, dpi, mp.recovery_band_rad, mp.ee_band_m, _push_warning(ra, by_name))
        kinds = [(kind,) for kind in RUN_FIGURES] if not isinstance(what, tuple) else [RUN_FIGURES]
        parts += [(rank, i, (*job, part)) for rank, part in enumerate(kinds)]
    parts.sort(key=lambda p: p[0])  # a stable sort: the runs' order within each rank
    return [job for _, _, job in parts], [i for _, i, _ in parts]


def _steal(pending: list, jobs: list) -> list:
    """The results of the figure jobs ``pending`` on a pool: the jobs no worker has started yet are drawn here,
    the last first, while the workers finish theirs (this process has nothing else to do by then)."""
    here: dict[int, dict] = {}
    for k in range(len(jobs) - 1, -1, -1):
        if not pending[k].cancel():  # started (or queued for a worker): so are the ones before it
            break
        here[k] = _run_figures(jobs[k])
    return [here[k] if k in here else f.result() for k, f in enumerate(pending)]


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "run"

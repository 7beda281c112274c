# Parameters of `panda-bench analyze` (docs/reference.md, Metrics). Every number the analysis uses is set here, once,
# and written next to the results (report "Metric definitions and parameters", metrics.json "parameters").
# Pass another file with `panda-bench analyze RESULTS_DIR --params FILE`; keys it omits keep these values.

metrics:                      # -> panda_bench_analysis.metrics.MetricParameters
  abs_band_rad: 0.01          # joint band for time to reach / absolute settling, rad (max over joints)
  rel_band: 0.02              # relative settling band, fraction of the step (0.02 = 2 %)
  ee_band_m: 0.001            # end-effector band for time to reach and recovery, m
  steady_window_s: 0.5        # steady-state error = mean |q_target - q| over the last part of a segment, s
  hf_cutoff_hz: 10.0          # jitter: the cut-off of the high-pass jitter (RMS, share and total variation of
                              # the applied torque above it) and the lowest frequency of the dominant one, Hz
  highpass_order: 4           # order of that Butterworth high-pass (zero-phase, applied forwards and backwards)
  welch_nperseg: 1024         # Welch segment length of the dominant frequency, samples (clipped to the signal)
  recovery_band_rad: 0.01     # a push is recovered when every joint's deviation is back in this band and stays, rad
  recovery_timeout_s: 3.0     # ... within this time after the push ends, s
  saturation_tol: 1.0e-9      # |tau| >= tau_max - tol counts as saturated, N·m
  startup_s: 0.5              # chatter (high-pass RMS, HF share) leaves out the first startup_s of a run, s ...
  transient_s: 0.5            # ... and transient_s after each move's start and each push's end (reported apart), s

analysis:                     # how the analysis applies the metrics
  rise_low: 0.1               # rise time from this fraction of the step ...
  rise_high: 0.9              # ... to this one
  min_step_rad: 0.05          # relative metrics (rise, 2 % settling, overshoot) only for joints moving at least this, rad
  ee_link: panda_link8        # end-effector frame for the Cartesian metrics (the flange)
  figure_dpi: 200             # resolution of the report's PNG figures (at least 200; SVG and PDF are vector)

statistics:                   # intervals over repeated runs (a study's seeds), panda_bench_analysis/stats.py
  confidence: 0.95            # of every interval (bootstrap of means and paired differences, Wilson for rates)
  resamples: 10000            # bootstrap resamples (scipy.stats.bootstrap, BCa)
  seed: 12345                 # of the bootstrap's generator, so the same results give the same intervals

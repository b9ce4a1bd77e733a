# Parameters of the `eta_monitor` node: `eta_monitor --ros-args --params-file config/eta_monitor.yaml`.
eta_monitor:
  ros__parameters:
    warn_eta: 0.2           # eta at or above which /diagnostics is WARN
    error_eta: 0.6          # ... ERROR
    confirm_time: 0.2       # s, an estimate must stay beyond warn_eta this long -> fault_detected
    disagree_eta: 0.3       # |eta_rls - eta_hat| beyond this ...
    disagree_time: 1.0      # s, ... for this long -> WARN "estimates disagree"
    rate_hz: 1000.0         # Hz, the driver's sample rate
    diagnostics_period_s: 0.5
    rls:
      forgetting: 0.98      # per 20 ms window: memory ~1 s
      decimation: 20        # samples per RLS window
      min_excitation_v: 0.2 # V, windows with less mean applied voltage are skipped

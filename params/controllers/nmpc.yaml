# Quaternion NMPC (thesis 4.5.2, Table 4.2): 10 ms x 2 s horizon, real-time iteration + HPIPM.
# Gains: the schema defaults (safemav.nmpc.params); Q_q = 5 I is the thesis' "low" orientation gain.
nmpc:
  ros__parameters:
    horizon_steps: 200
    dt_s: 0.01
    rate_hz: 100.0
    deadline_ms: 40.0                      # core fallback only beyond this; ticks over 10 ms are counted as misses
    state_timeout_s: 0.1

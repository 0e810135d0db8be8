# Per-motor thrust commands from the control allocation (thesis 4.5.3, eq 4.6-4.8).
# Motor i (index i-1) sits at 30 deg + 60 deg (i-1) CCW from body x (Fig 4.3).
std_msgs/Header header
float64[6] thrust_n        # signed thrust per motor [N]; negative = reversed rotation
bool[6] reversed           # motor commanded to spin in its inverted direction (d_i = 1)
bool[6] failed             # motor treated as failed by the allocation (forced to 0 N)
float64[4] wrench_cmd      # requested [Mx, My, Mz, T] in B [N m, N]
float64[4] wrench_achieved # A(d) f actually produced [N m, N]
bool saturated             # requested wrench was not feasible

# Motor health from the fault-identification EKF (thesis 4.7, eq 4.10-4.12).
# L(h) = 1.05 / (1 + exp(-h)): ~1 healthy, -> 0 for a stopped motor/propeller.
std_msgs/Header header
float64[6] health          # L(h_i)
float64[6] health_lower    # L(h_i - 3 sigma_i)
float64[6] health_upper    # L(h_i + 3 sigma_i); failure declared when < 0.5
bool[6] failed
float64[6] thrust_est_n    # estimated motor thrust f_i [N]
uint32 false_alarm_count   # failures declared on motors the operator/sim marked healthy (0 if unknown)

# Per-tick statistics of an optimisation-based controller (NMPC, linear MPC, allocation).
std_msgs/Header header
string solver               # e.g. nmpc/rti-hpipm
float64 solve_time_ms
float64 deadline_ms
uint32 iterations
string status               # ok, fallback:<reason>, ...
bool fallback
bool deadline_missed
uint64 tick
uint64 deadline_misses      # cumulative
uint64 fallbacks            # cumulative
float64 cost

# Mission state machine (landing: Fig 3.10; waypoint/showcase missions likewise).
std_msgs/Header header
string mission              # e.g. showcase, landing, writing
string state                # e.g. Idle, TakeOff, Waypoint, Follow, LandP1, LandP2, Landed, Hold, Abort
string previous_state
string reason               # why the last transition happened
float64 time_in_state_s
uint32 waypoint_index
uint32 waypoint_count
bool armed

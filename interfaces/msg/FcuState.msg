# State of the flight controller link (PixRacer / PX4 or the emulator), published by the MAVLink node.
std_msgs/Header header
bool connected              # heartbeat seen within the timeout
bool armed
string mode                 # PX4 main mode name: MANUAL, POSCTL, OFFBOARD, AUTO.LAND, ...
uint32 custom_mode
string output_mode          # what the node streams: none, attitude, motors
float64 heartbeat_age_s
float64 imu_rate_hz
uint64 rx_messages
uint64 rx_errors            # malformed / CRC-failed frames
uint64 tx_messages
uint64 stale_commands_dropped

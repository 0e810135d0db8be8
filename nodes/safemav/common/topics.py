"""Names of every topic and service of the graph (the contract between nodes).

| name | type | rate | frame |
|---|---|---|---|
see README.md "Topics" for the table; keep both in sync.
"""
CLOCK = "/clock"                          # rosgraph_msgs/Clock, sim only
IMU = "/imu"                              # sensor_msgs/Imu, 400 Hz, frame imu (FLU, IMU frame S)
MOCAP_POSE = "/mocap/pose"                # geometry_msgs/PoseStamped, 100 Hz, world (ENU) → marker frame V
BATTERY = "/battery"                      # sensor_msgs/BatteryState, 2 Hz (the FCU's BATTERY_STATUS)
FCU_STATE = "/fcu/state"                  # safemav_interfaces/FcuState, 2 Hz + on change
ODOMETRY = "/odometry"                    # nav_msgs/Odometry, 400 Hz, world → body (B, FLU)
REFERENCE = "/reference"                  # trajectory_msgs/MultiDOFJointTrajectory, horizon references, 20-100 Hz
WRENCH_CMD = "/control/wrench"            # geometry_msgs/WrenchStamped, 100 Hz, body: torque = M_B, force.z = T
MOTOR_COMMANDS = "/motor_commands"        # safemav_interfaces/MotorCommands, 100 Hz
ATTITUDE_SETPOINT = "/attitude_setpoint"  # safemav_interfaces/AttitudeThrust, 20-100 Hz
MOTOR_HEALTH = "/motor_health"            # safemav_interfaces/MotorHealth, 400 Hz (fault EKF)
NMPC_PATH = "/nmpc/predicted_path"        # nav_msgs/Path, 10 Hz (downsampled horizon)
NMPC_STATS = "/nmpc/stats"                # safemav_interfaces/SolverStats, 100 Hz
MPC_STATS = "/mpc/stats"                  # safemav_interfaces/SolverStats
ALLOCATION_STATS = "/allocation/stats"    # safemav_interfaces/SolverStats, 100 Hz
MISSION_STATE = "/mission/state"          # safemav_interfaces/MissionState, 2 Hz + on change, latched
TARGET = "/target"                        # safemav_interfaces/TargetState, 20 Hz
CAMERA_IMAGE = "/camera/image"            # sensor_msgs/Image, 20 Hz, camera frame
ARM_COMMAND = "/arm/command"              # safemav_interfaces/ArmCommand, 100 Hz
ARM_JOINT_STATES = "/arm/joint_states"    # sensor_msgs/JointState, 100 Hz, measured servo angles
ARM_FORCE = "/arm/force"                  # geometry_msgs/WrenchStamped, 100 Hz, force sensor: force.z = contact force along the pen
ARM_EE_REFERENCE = "/arm/reference/end_effector"  # geometry_msgs/PointStamped, 100 Hz, world: r_WE^r
ARM_MAV_REFERENCE = "/arm/reference/mav"  # geometry_msgs/PointStamped, 100 Hz, world: r_WB^r (eq 5.12)
ARM_FORCE_REFERENCE = "/arm/reference/force"  # geometry_msgs/WrenchStamped, 100 Hz: force.z = f_c^r
ARM_SURFACE = "/arm/surface"              # geometry_msgs/PoseStamped, latched, world -> contact frame T (T_WT)
GROUND_TRUTH_END_EFFECTOR = "/ground_truth/end_effector"  # geometry_msgs/PointStamped, 100 Hz, world, sim only
GROUND_TRUTH_CONTACT = "/ground_truth/contact_force"  # geometry_msgs/WrenchStamped, world, wall on pen, sim only
GROUND_TRUTH = "/ground_truth/odometry"   # nav_msgs/Odometry, 100 Hz, sim only, evaluation only
GROUND_TRUTH_MOTORS = "/ground_truth/motors"  # safemav_interfaces/MotorCommands (actual thrusts), sim only
GROUND_TRUTH_TARGET = "/ground_truth/target"  # nav_msgs/Odometry, 100 Hz, sim only, evaluation only (landing pattern)
SIM_LOCKSTEP_POSE = "/sim/lockstep/pose"  # std_msgs/Header, sim lockstep only: stamp of each pose the estimator took
DIAGNOSTICS = "/diagnostics"              # diagnostic_msgs/DiagnosticArray, 1 Hz per node + on events

SRV_ARM = "/fcu/arm"                      # safemav_interfaces/Arm
SRV_MISSION = "/mission/command"          # safemav_interfaces/SetMissionMode
SRV_INJECT_FAULT = "/sim/inject_fault"    # safemav_interfaces/InjectFault (sim only)
SRV_SIM_START = "/sim/start"              # std_srvs/Trigger (sim only): start the clock of a held simulator

WORLD_FRAME = "world"
BODY_FRAME = "body"
IMU_FRAME = "imu"

"""Parameters of the uXRCE-DDS link to PX4 (node ``px4_dds``, issue 21).

The defaults follow PX4's own ROS 2 conventions (topics ``/fmu/in/*`` and ``/fmu/out/*`` without a
namespace, MAVLink system 1, component 1) and the MAVLink link's thrust models and freshness rules.
"""
from __future__ import annotations

from dataclasses import dataclass

from safemav.common.params import param, section
from safemav.common.vehicle import N_MOTORS, Vehicle
from safemav.mavlink.core import ImuNoise, ThrustCommandModel

OUTPUT_MODES = ("none", "motors", "wrench", "attitude")
PX4_MAX_MOTORS = 12          # ActuatorMotors.NUM_CONTROLS


@dataclass(frozen=True)
class Px4DdsParams:
    vehicle: Vehicle = section(Vehicle)
    thrust: ThrustCommandModel = section(ThrustCommandModel)   # attitude mode: the MAVLink link's model
    imu_noise: ImuNoise = section(ImuNoise)
    namespace: str = param("", doc="PX4's UXRCE_DDS_NS / PX4_UXRCE_DDS_NS: topics become /NS/fmu/...; '' = none")
    target_system: int = param(1, lo=1, hi=255, doc="PX4's MAV_SYS_ID (VehicleCommand.target_system)")
    target_component: int = param(1, lo=0, hi=255, doc="PX4 autopilot component (VehicleCommand.target_component)")
    source_system: int = param(1, lo=1, hi=255, doc="VehicleCommand.source_system: acks come back to it")
    source_component: int = param(191, lo=1, hi=65535,
                                  doc="VehicleCommand.source_component (191 = onboard computer); acks are "
                                      "matched on it, acks to other components are not ours")
    output_mode: str = param("motors", choices=OUTPUT_MODES,
                             doc="motors: OffboardControlMode.direct_actuator + ActuatorMotors; wrench: "
                                 "thrust_and_torque + VehicleThrustSetpoint/VehicleTorqueSetpoint (PX4's "
                                 "allocation); attitude: attitude + VehicleAttitudeSetpoint")
    offboard_rate_hz: float = param(10.0, gt=2.0, hi=100.0, unit="Hz",
                                    doc="OffboardControlMode heartbeat while a fresh setpoint exists (PX4 needs "
                                        "> 2 Hz before and during OFFBOARD)")
    stream_rate_hz: float = param(50.0, lo=20.0, hi=500.0, unit="Hz",
                                  doc="re-send the last fresh setpoint this often (a fresh one goes out at once)")
    max_command_age_s: float = param(0.25, gt=0, hi=2.0, unit="s",
                                     doc="a setpoint older than this is never sent; heartbeat and stream stop "
                                         "(PX4's offboard-loss failsafe COM_OF_LOSS_T / COM_OBL_RC_ACT takes over)")
    max_future_stamp_s: float = param(0.05, lo=0, hi=1.0, unit="s",
                                      doc="setpoints stamped further in the future are rejected")
    motor_to_output: tuple[int, ...] = param([0, 1, 2, 3, 4, 5], length=N_MOTORS, lo=0, hi=PX4_MAX_MOTORS - 1,
                                             doc="PX4 motor index (0-based, ActuatorMotors.control[k] = PX4 motor "
                                                 "k+1) that is safemav motor i. A frame wired as PX4's Hexa-X: "
                                                 "safemav.mavlink.core.PX4_HEXA_X_ORDER = [2, 1, 5, 3, 0, 4]")
    ca_r_rev: int = param(63, lo=0, hi=4095,
                          doc="PX4's CA_R_REV bitmask on the vehicle (bit k = PX4 motor k+1 reversible), sent as "
                              "ActuatorMotors.reversible_flags; a negative command for a motor outside it is "
                              "clipped to 0 and counted (reverse_blocked)")
    thrust_scale_n: float = param(0.0, lo=0.0, hi=1000.0, unit="N", assumed=True,
                                  doc="wrench mode: collective thrust [N] that VehicleThrustSetpoint.xyz[2] = -1 "
                                      "means; 0 = six motors at full command at the measured voltage (eq 2.8/2.9). "
                                      "Must agree with PX4's allocation (CA_ROTOR*_CT, THR_MDL_FAC)")
    torque_scale_nm: tuple[float, ...] = param([1.0, 1.0, 0.3], length=3, gt=0.0, hi=100.0, unit="N m",
                                               assumed=True,
                                               doc="wrench mode: body torque [N m] about x, y, z that a normalised "
                                                   "VehicleTorqueSetpoint of 1 means (identify against PX4's "
                                                   "allocation on the vehicle)")
    nominal_voltage_v: float = param(15.2, gt=0, hi=60, unit="V",
                                     doc="used by the thrust models until a battery voltage is measured")
    voltage_min_v: float = param(6.0, gt=0, unit="V", doc="readings below are implausible and rejected")
    voltage_max_v: float = param(30.0, gt=0, unit="V", doc="readings above are implausible and rejected")
    voltage_filter_tau_s: float = param(0.5, lo=0, hi=30, unit="s", doc="low-pass on the measured voltage")
    battery_timeout_s: float = param(5.0, gt=0, hi=120, unit="s",
                                     doc="older voltage readings fall back to nominal_voltage_v")
    attitude_timeout_s: float = param(0.2, gt=0, hi=5, unit="s",
                                      doc="FCU attitude older than this is not put into /imu")
    link_timeout_s: float = param(2.0, gt=0.1, hi=30, unit="s",
                                  doc="no /fmu/out message for this long (wall time) → link lost")
    command_timeout_s: float = param(0.5, gt=0, hi=10, unit="s", doc="wait for VehicleCommandAck per attempt")
    command_retries: int = param(3, lo=0, hi=20, doc="re-sends of a VehicleCommand without ack")
    offboard_on_arm: bool = param(True, doc="an arm request first switches PX4 to OFFBOARD")
    imu_frame_id: str = param("imu")
    imu_stamp: str = param("fcu_offset", choices=("receive", "fcu", "fcu_offset"),
                           doc="how /imu is stamped (safemav.mavlink.clock): receive time, PX4 time as is "
                               "(simulation on the graph clock), PX4 time + smallest observed offset")
    px4_timestamps: str = param("synced", choices=("synced", "boot"),
                                doc="timestamp of /fmu/in messages: synced = graph clock µs (the client's "
                                    "timesync, UXRCE_DDS_SYNCT=1, maps it to PX4 time); boot = PX4 boot time, "
                                    "graph time minus the offset learnt from /fmu/out stamps (UXRCE_DDS_SYNCT=0)")
    fcu_state_rate_hz: float = param(2.0, gt=0, hi=50, unit="Hz")

    def validate(self):
        if len(set(self.motor_to_output)) != N_MOTORS:
            raise ValueError(f"motor_to_output {list(self.motor_to_output)} must name 6 different PX4 motors")
        if self.voltage_min_v >= self.voltage_max_v:
            raise ValueError("voltage_min_v must be < voltage_max_v")
        if not self.voltage_min_v <= self.nominal_voltage_v <= self.voltage_max_v:
            raise ValueError("nominal_voltage_v must lie within [voltage_min_v, voltage_max_v]")
        if self.offboard_rate_hz > self.stream_rate_hz:
            raise ValueError("offboard_rate_hz must not exceed stream_rate_hz")

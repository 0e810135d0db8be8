"""Parameter schema of the bridge node (``params/bridge.yaml``, node name ``bridge``)."""
from __future__ import annotations

import re
from dataclasses import dataclass

from safemav.common.params import param, section

VEHICLE_ID_RE = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")


@dataclass(frozen=True)
class ZenohParams:
    config: str = param("", doc="Zenoh JSON5 template of the onboard session; empty: the shipped "
                            "bridge/config/bridge.json5")
    keys_dir: str = param("", doc="certificates + credentials made by `safemav gcs keys`; empty: "
                              "$SAFEMAV_BRIDGE_KEYS or ./.cache/safemav/bridge")
    listen: str = param("tls/127.0.0.1:7447", doc="endpoint the ground station connects to (tls/ only)")

    def validate(self):
        if not self.listen.startswith("tls/"):
            raise ValueError(f"zenoh.listen = {self.listen!r}: must be a tls/ endpoint (security is not optional)")


@dataclass(frozen=True)
class RateParams:
    """Per-topic forwarding rate limits onboard → ground [Hz]; 0 disables the topic."""
    odometry_hz: float = param(20.0, lo=0, hi=1000, unit="Hz")
    mission_state_hz: float = param(10.0, lo=0, hi=1000, unit="Hz")
    motor_health_hz: float = param(10.0, lo=0, hi=1000, unit="Hz")
    nmpc_stats_hz: float = param(10.0, lo=0, hi=1000, unit="Hz")
    mpc_stats_hz: float = param(5.0, lo=0, hi=1000, unit="Hz")
    allocation_stats_hz: float = param(5.0, lo=0, hi=1000, unit="Hz")
    fcu_state_hz: float = param(5.0, lo=0, hi=1000, unit="Hz")
    battery_hz: float = param(2.0, lo=0, hi=1000, unit="Hz")
    target_hz: float = param(5.0, lo=0, hi=1000, unit="Hz")
    diagnostics_hz: float = param(5.0, lo=0, hi=1000, unit="Hz", doc="all /diagnostics messages, merged")
    camera_image_hz: float = param(2.0, lo=0, hi=30, unit="Hz")


@dataclass(frozen=True)
class LinkParams:
    timeout_s: float = param(3.0, gt=0, hi=600, unit="s", doc="no valid ground heartbeat for this long = link lost")
    policy: str = param("hold", choices=("continue", "hold", "land"),
                        doc="sent to the mission on link loss while flying")
    retry_s: float = param(1.0, gt=0, hi=60, unit="s", doc="retry period if the mission refuses/does not answer")
    check_hz: float = param(10.0, gt=0, hi=100, unit="Hz")


@dataclass(frozen=True)
class CommandParams:
    geofence_min: list[float] = param([-10.0, -10.0, 0.0], length=3, unit="m", doc="world ENU box lower corner")
    geofence_max: list[float] = param([10.0, 10.0, 5.0], length=3, unit="m", doc="world ENU box upper corner")
    max_goto_distance_m: float = param(10.0, gt=0, hi=1000, unit="m", doc="goal distance from current position")
    max_setpoint_speed_mps: float = param(3.0, gt=0, hi=50, unit="m/s",
                                          doc="successive goto goals may not move faster than this")
    rate_per_s: float = param(2.0, gt=0, hi=100, unit="1/s", doc="token-bucket refill per sender (abort exempt)")
    burst: int = param(4, lo=1, hi=100, doc="token-bucket size per sender")
    window_s: float = param(10.0, gt=0, hi=300, unit="s", doc="accepted |t_envelope - t_onboard| (wall clocks)")
    max_payload_bytes: int = param(4096, lo=256, hi=65536)
    service_timeout_s: float = param(3.0, gt=0, hi=60, unit="s")
    state_timeout_s: float = param(2.0, gt=0, hi=60, unit="s", doc="mission state older than this = unknown")

    def validate(self):
        if any(lo >= hi for lo, hi in zip(self.geofence_min, self.geofence_max)):
            raise ValueError("commands.geofence_min must be below geofence_max on every axis")


@dataclass(frozen=True)
class BridgeParams:
    vehicle_id: str = param("mav1", doc="Zenoh key prefix (zenoh-bridge-ros2dds namespace), e.g. mav1/odometry")
    zenoh: ZenohParams = section(ZenohParams)
    rates: RateParams = section(RateParams)
    link: LinkParams = section(LinkParams)
    commands: CommandParams = section(CommandParams)
    camera_decimation: int = param(2, lo=1, hi=16, doc="forward every k-th image row and column")
    status_hz: float = param(1.0, gt=0, hi=50, unit="Hz", doc="bridge status (JSON) to the ground")

    def validate(self):
        if not VEHICLE_ID_RE.match(self.vehicle_id):
            raise ValueError(f"vehicle_id = {self.vehicle_id!r}: must be chunks of [A-Za-z0-9_-] separated by /")

"""Moving-target tracking and landing on a moving platform (thesis 3.6, MBZIRC 2017).

* :mod:`.render`  — downward fisheye camera simulation of the AprilTag landing pattern on a
  figure-eight ground vehicle (``Renderer``, ``target_state``, ``camera_pose``, ``FisheyeCamera``).
* :mod:`.core`    — tag detection, warped-template keypoint tracking and the target EKF of
  eq 3.20-3.25 (``TargetTracker.process(t, image, T_WC) -> TargetEstimate``).
* :mod:`.landing` — the Fig 3.10 mission state machine and Fig 3.9 reference generation with the
  Table 3.2 parameters (``LandingMission.update(t, MavState, TargetEstimate) -> (mode, Reference)``).
* :mod:`.sim`     — closed-loop kinematic landing harness (``run_landing``).
* :mod:`.vehicle` — the ground vehicle as one pure function of time (``GroundVehicle``), shared by the
  camera simulation and the simulator's moving-platform contact (:mod:`safemav.sim.platform`).
* :mod:`.camsim`  — node ``target``: ground vehicle + downward camera rendered from the sim's ground
  truth at 20 Hz (``CameraSimNode``); :mod:`.node` — the tracker node.
* :mod:`.bench`   — ``bench('tracker')``.

Pure cores (render, core, landing, sim, vehicle): numpy / OpenCV only, no rclpy, no clock.
"""

"""Vehicle simulator (plant, sensors, disturbances) and the PixRacer/PX4 MAVLink emulator.

Pure cores: :mod:`.core` (``Plant``), :mod:`.schema` (``PlantParams``, ``SimConfig``),
:mod:`.kernel` (numba step), :mod:`.px4` (PX4-like flight stack).  :mod:`.emulator` adds the
MAVLink 2 UDP endpoint, lockstep timing and ``run_hover``; :mod:`.node` is the ROS node.
Import what you need from the submodules (this package imports nothing heavy by itself).
"""

"""The robot interface (LeRobot's shape: connect, get_observation, send_action,
disconnect) that recording, deployment and evaluation drive, its safety layer, and its
implementations: the simulated world (`sim_robot.py`, the only module here that imports
the simulator) and, as they land, the hardware adapters (xArm7, DenseTact, RealSense)."""

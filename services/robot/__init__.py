"""``pcsa-link robot``: the robot simulator in real time (or ``time_scale`` times faster).

settings.py  RobotSettings (PCSA_ROBOT_*, [robot])
main.py      the node: the command gate's verdicts, the vehicle, odometry, scans, status
"""

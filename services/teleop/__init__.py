"""``pcsa-link teleop``: the operator's side, sending motion commands at the control rate.

settings.py  TeleopSettings (PCSA_TELEOP_*, [teleop])
drivers.py   what to command each control period: autopilot, script, keyboard
main.py      the node: signs and sends commands, reads the robot's status
"""

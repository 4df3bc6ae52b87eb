"""The simulated world the live stack and the benchmarks run in.

scenario.py    a scenario as data: the map, the course, every noise parameter
simulation.py  a true vehicle driving the course; its noisy odometry and scans
robot.py       the simulated robot: its command gate (teleop safety), vehicle and sensors
fleet.py       many robots on one course: ids, starts, which shard owns which robot
"""

"""The wireless link's impairment model, time given as an argument.

profile.py   what a link profile says (loss, delay, jitter, bandwidth, outages), as data
emulator.py  one direction of the link: each message delivered when due, or dropped
"""

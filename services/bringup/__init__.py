"""Bringing the stack up on this machine.

settings.py     UpSettings (PCSA_UP_*, [up]); bounds taken from the children's fields
commands.py     each child's settings object, and its ``pcsa-link`` arguments from it
up.py           ``pcsa-link up``: start in order, merge the logs, restart, stop in stages
healthcheck.py  ``pcsa-link healthcheck``: the container health check of every service
"""

"""``pcsa-link hub``: a Zenoh router for the other services to connect to.

settings.py  HubSettings (PCSA_HUB_*, [hub])
main.py      the router session until SIGINT or SIGTERM
"""

"""Recordings, and the live run seen as one.

settings.py           RecorderSettings and FoxgloveSettings
recorder.py           ``pcsa-link record``: every message into one MCAP file
foxglove.py           ``pcsa-link foxglove``: the live run on a Foxglove WebSocket server
foxglove_channels.py  the Foxglove channels derived from our messages (both use them)
replay.py             ``pcsa-link replay``, ``recover``, ``export``: recordings offline
"""

"""``pcsa-link api``: the pose API front, scaling apart from the filters.

settings.py  FrontSettings (PCSA_API_*, [api])
main.py      the pose cache, the ASGI fast path of the pose, the rest asked of the shards
"""

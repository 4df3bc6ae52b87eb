"""Security: who may say what on the hub.

signing.py       Ed25519 signatures of commands and telemetry, and their verification
tls.py           a project CA, a certificate per identity, the hub's access control
provisioning.py  ``pcsa-link keys init DIR``: the key directory a secure stack runs from
files.py         key files written with their mode from the first byte
"""

"""The runnable shells around the library, one package per process, each with its
``settings.py`` and ``main.py``:

    hub/  link/  robot/  teleop/  estimator/  front/   the processes of the live stack
    recording/   the recorder, the Foxglove server, replay, recover and export
    bringup/     ``pcsa-link up`` (the whole stack) and the container health check
    bench/       ``pcsa-link bench …``: one module per benchmark, one page writer
    security/    signing, TLS and access control, key provisioning (``pcsa-link keys``)
    common/      the CLI, the settings and options, the shell (signals, logs), HTTP, processes
"""

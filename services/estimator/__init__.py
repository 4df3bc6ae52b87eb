"""``pcsa-link estimator``: the SLAM estimator service and its HTTP API (default 127.0.0.1:8000).

Consumes the telemetry the downlink delivers to the ground network (``pcsa/*/robot/odom``
and ``…/scan``), runs one
filter per robot id seen (FastSLAM 2.0, PCSA, GFA … as configured; ``pcsa_link.live`` tracks
sequence numbers: lost, late and duplicate telemetry is counted and a gap in odometry is
bridged) and serves:

    GET /healthz                      200 while the filter worker runs (503 otherwise)
    GET /readyz                       503 until the worker runs and some robot has an estimate
    GET /robots                       the robots seen
    GET /robots/{id}/pose             pose, covariance, stamp and age
    GET /robots/{id}/pose/stream      the poses as server-sent events
    GET /robots/{id}/map              landmarks: id, mean, covariance
    GET /robots/{id}/trajectory       estimated poses over time (?since=, ?max_points=)
    GET /robots/{id}/stats            algorithm, particles, N_eff, update latency, messages
    GET /stats                        service-wide: malformed payloads by kind, queue, shards
    GET /config                       the settings a replay needs
    GET /metrics                      Prometheus text format
    GET /openapi.json                 the OpenAPI document

It answers the same questions over Zenoh (``pcsa/{id}/estimate/api/{pose,map,trajectory,
stats,particles}``, ``queries.py``) for the pose API front (``pcsa-link api``). With
``--shard NAME`` it serves a share of a fleet beside other shards and takes over a dead
shard's robots (``shard.py``).

The package, one responsibility per module:

    main.py        ``main(settings)``: the session, the subscribers, the HTTP server
    settings.py    EstimatorSettings (PCSA_ESTIMATOR_*, [estimator])
    core.py        the decode-and-filter loop (replay and ``bench record`` drive it too)
    snapshot.py    the immutable per-robot snapshot handlers read, and the response models
    tracks.py      one robot on the worker's side, and its stats
    checkpoint.py  each robot's filter written to ``state_dir`` and read back
    exchange.py    a shard's checkpoints to and from the other shards over Zenoh, signed
    shard.py       the shards' split of the fleet (liveliness), takeover
    feeds.py       a shard's subscribers, one per robot it serves; the history at a takeover
    queries.py     the Zenoh queryable answering for the robots served here
    worker.py      the queue and the supervised worker thread behind Zenoh's callbacks
    api.py         the routers, their typed dependencies, and the lifespan owning the worker
    prometheus.py  the Prometheus collector (``GET /metrics``)
"""

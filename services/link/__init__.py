"""``pcsa-link link``: the wireless link emulator, a Zenoh bridge through impairment profiles,
and its control API (Toxiproxy-shaped), by default on 127.0.0.1:8001:

    GET  /healthz                          alive
    GET  /links                            both directions' profiles
    GET  /links/{direction}                one profile (direction: uplink | downlink)
    PUT  /links/{direction}                replace it (a LinkProfile as JSON)
    PATCH /links/{direction}               merge fields into it
    POST /links/{direction}/outage         {"seconds": s}: drop everything for s seconds
    DELETE /links/{direction}/outage       end running outages now
    GET  /links/{direction}/stats          sent, delivered, dropped by cause, latency …
    POST /reset                            both directions back to "perfect", stats cleared
    GET  /routes                           between two networks: the routes and their counts
    PUT  /routes/{index}/profile           a route's own profile (DELETE: its direction's)

Each robot's messages meet the direction's (shared) emulator unless the robot has a profile
of its own; ``/robots/{robot}/links/{direction}`` (GET, PUT, PATCH, DELETE to share again),
``…/outage`` and ``…/stats`` act on that robot alone, and ``GET /robots`` lists them.

Changes take effect on the next message. A bad profile gets a 422 naming the field. When a
token is configured (``PCSA_LINK_TOKEN`` or ``--token-file``, never on the command line), a
request that changes state without ``Authorization: Bearer <token>``
gets a 401.

The package, one responsibility per module:

    settings.py       LinkSettings (PCSA_LINK_*, [link]): one hub, or two networks
    routes.py         Direction, Route: DIRECTION[:PROFILE]=KEYEXPR, the default routes
    state.py          LinkState: the emulators in force, their lock, the service clock
    scheduler.py      Scheduler: each delivery run at its due time, in order
    bridge.py         LinkBridge: our keys on one hub, renamed on the way
    radio.py          RadioBridge: between two networks, any key unchanged (samples,
                      queries, liveliness tokens), no echo
    api.py            the control API over the state (``create_link_app``)
    main.py           ``main(settings)``: session, bridge, stats publisher, API
    client.py         ``LinkControl``: the API from tests and scripts
    testing.py        ``two_networks()``: two routers and the link, for users' own tests
    pytest_plugin.py  the ``link_control`` and ``two_networks`` fixtures for users' suites
"""

"""The HTTP routes of the control plane, one module per resource (``services.control.app``
mounts them).

    pages     /, /healthz, /metrics (Prometheus)
    runs      /runs, /runs/{id}, stop, scale, league; /presets
    streams   /runs/{id}/metrics, /runs/{id}/events
    files     /runs/{id}/checkpoints, /runs/{id}/replays
    jobs      /evaluations, /crossplay

Routes validate, call the ``RunManager`` or one of its parts, and shape the reply.
"""

"""The control plane's HTTP app, by its documented name: ``services.api.create_app``.

    app = create_app(ServiceSettings())        # what `swarm serve` runs on uvicorn

The app and its routes live in ``services.control`` (``app``, ``routes``).
"""

from services.control.app import create_app

__all__ = ["create_app"]

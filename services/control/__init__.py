"""The HTTP control plane: the FastAPI app (``app``) and its routes (``routes``), the run
manager and its parts (``admission``, ``run_views``, ``run_files``, ``jobs``), the SQLite store,
settings, the Prometheus exposition and the dashboard page (``static/``)."""

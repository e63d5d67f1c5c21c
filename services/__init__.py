"""The service around the learners, one package per concern:

    services.runtime   one run on Ray: coordinator, rollout workers, learner actors, replay
                       shards and their rate limiter, the on-policy segment queue, the run host
                       and the typed messages between them
    services.jobs      Ray tasks beside the runs: evaluations, cross-play tables, the policies
                       they play
    services.control   the HTTP control plane: the app and its routes, the run manager and its
                       parts (admission, views, run files, jobs), the SQLite store, settings,
                       Prometheus, the dashboard
    services.cli       the ``swarm`` command line, one module per command group
    services.logs      logging, configured once by ``swarm``

``services.api.create_app`` builds the HTTP app.  README.md has a table of which module does
what.  Imports run one way: cli -> control -> jobs, runtime (and every package -> agents -> envs);
``tests/test_layout.py`` checks it.
"""

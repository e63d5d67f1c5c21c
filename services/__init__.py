"""The service around the learners: Ray actors (rollout workers, replay shards, learners, the
run coordinator and host), the control plane (manager, store, HTTP routes, dashboard) and the
``swarm`` command line.  README.md has a table of which module does what."""

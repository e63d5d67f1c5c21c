"""One training run on Ray: the coordinator and the actors it starts (rollout workers, learner
actors, replay shards behind their rate limiter, the on-policy segment queue), the run host
that keeps a coordinator alive for the control plane, and the typed messages between them."""

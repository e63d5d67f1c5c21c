"""Ray tasks beside the training runs: evaluations of a run's policies and cross-play tables
over many policies (``crossplay``), and the policies they load, from checkpoints or scripted
rungs (``policies``).  The control plane starts and collects them (``services.control.jobs``)."""

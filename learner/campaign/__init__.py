"""mfrl.learner.campaign: one falsification campaign - config, simulators, learner daemon, ``mfrl-learner``."""

"""mfrl.learner: MF-RL-falsify (Algorithm 1 of the paper) and its command line."""

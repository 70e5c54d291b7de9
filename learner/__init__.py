"""mfrl.learner: MF-RL-falsify, the paper's algorithm (knowledge, planner, mfrl, plausibility, results).

Subpackages: ``campaign`` runs one campaign (config, simulators, daemon, the ``mfrl-learner``
command); ``study`` runs the Monte Carlo study (trials, database, statistics, report).
"""

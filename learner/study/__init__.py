"""mfrl.learner.study: the Monte Carlo study - trials, SQLite results, statistics, figures and report."""

#!/bin/sh
# Regenerate the committed results in docs/results/ (run from anywhere, with the venv active):
#   the paper study (about 40 s on 2 cores) and the costly study (about 5 minutes).
# It uses databases of its own (results/committed/), so a smoke run of the README's study
# commands (--trials 2 into results/paper-study.sqlite) can never end up in the committed report.
set -e
cd "$(dirname "$0")/.."
mfrl-learner experiment examples/paper-study.toml --db results/committed/paper-study.sqlite
mfrl-learner report results/committed/paper-study.sqlite --out docs/results
mfrl-learner experiment examples/costly-study.toml --db results/committed/costly-study.sqlite
mfrl-learner report results/committed/costly-study.sqlite --out docs/results/costly

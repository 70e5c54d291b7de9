#!/bin/sh
# Regenerate the committed results in docs/results/ (run from anywhere, with the venv active):
#   the paper study (about 40 s on 2 cores), the costly study (about 5 minutes), the
#   100-trial study and the four ablation studies (a few minutes each).
# It uses databases of its own (results/committed/), so a smoke run of the README's study
# commands (--trials 2 into results/paper-study.sqlite) can never end up in the committed report.
set -e
cd "$(dirname "$0")/.."
mfrl-learner experiment examples/paper-study.toml --db results/committed/paper-study.sqlite
mfrl-learner report results/committed/paper-study.sqlite --out docs/results
python benchmarks/study_figures.py results/committed/paper-study.sqlite > docs/results/study-figures.txt
mfrl-learner experiment examples/costly-study.toml --db results/committed/costly-study.sqlite
mfrl-learner report results/committed/costly-study.sqlite --out docs/results/costly
# the same study with 100 trials (SF and MF at R_inc 0 and 5), and the four ablations (study ids 1-4)
mfrl-learner experiment examples/paper-study-100.toml --db results/committed/paper-study-100.sqlite
mfrl-learner report results/committed/paper-study-100.sqlite --out docs/results/paper-study-100
python benchmarks/study_figures.py results/committed/paper-study-100.sqlite > docs/results/paper-study-100/study-figures.txt
study=0
for name in no-dead-end optimism-model known-per-fidelity beta-50; do
  study=$((study + 1))
  mfrl-learner experiment "examples/ablations/$name.toml" --db results/committed/ablations.sqlite
  mfrl-learner report results/committed/ablations.sqlite --study "$study" --out "docs/results/ablations/$name"
  python benchmarks/study_figures.py results/committed/ablations.sqlite --study "$study" > "docs/results/ablations/$name/study-figures.txt"
done

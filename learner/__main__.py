"""``python -m mfrl.learner`` is ``mfrl-learner``."""
import sys

from mfrl.learner.campaign.cli import main

sys.exit(main())

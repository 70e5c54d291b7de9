"""A simulator that dies mid-search: the search stops, names it, and keeps what it found."""
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import SimulatorUnavailable
from mfrl.services.gridworld import GridWorld


class DiesAfter(GridWorld):
    def __init__(self, n):
        super().__init__("high")
        self.left = n

    def sample(self, state, action, seed):
        self.left -= 1
        if self.left < 0:
            raise SimulatorUnavailable("simulator gridworld/high/abc did not answer")
        return super().sample(state, action, seed)


def test_dead_simulator_stops_search_with_named_error_and_keeps_failures():
    learner = MFRLFalsify([DiesAfter(500)], None, LearnerSettings(), seed=0)
    result = learner.search((0, 0, 3, 0), 1000)
    assert result.stopped_early and result.iterations < 1000
    assert "SimulatorUnavailable" in result.error and "gridworld/high/abc" in result.error
    assert result.scenarios and result.failures  # found before the crash, not lost
    assert result.samples["high"] == 500
    assert result.to_dict()["error"] == result.error

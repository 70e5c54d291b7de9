"""LearnerSettings: the paper's defaults, and every bound checked with a message naming it."""
import msgspec
import pytest

from mfrl.learner.planner import PlannerSettings
from mfrl.learner.settings import LearnerSettings


def test_defaults_are_the_papers():
    s = LearnerSettings()
    assert (s.gamma, s.epsilon, s.delta, s.beta, s.m_known, s.m_unknown, s.t_max, s.r_inc) == (
        0.95, 0.25, 0.5, 1250.0, 10, 5, 20, 0.0)
    assert (s.plausibility_samples, s.fidelity_check, s.convergence, s.vi_tolerance, s.vi_max_sweeps) == (
        20, True, "met", 1e-6, 10_000)
    assert (s.ce_population, s.ce_elite_fraction, s.ce_smoothing, s.trust_deterministic) == (25, 0.2, 0.7, False)
    assert PlannerSettings() == PlannerSettings(gamma=0.95, tolerance=1e-6, max_sweeps=10_000)


@pytest.mark.parametrize("field, bad, good", [
    ("gamma", 0.0, 0.01), ("gamma", 1.0, 0.99), ("epsilon", 0.0, 0.01), ("delta", 0.0, 0.01),
    ("delta", 1.0, 0.99), ("m_known", 0, 1), ("m_unknown", 0, 1), ("t_max", 0, 1), ("r_inc", -0.5, 0.0),
    ("plausibility_samples", 0, 1), ("vi_tolerance", 0.0, 1e-12), ("vi_max_sweeps", 0, 1),
    ("ce_population", 0, 1), ("ce_elite_fraction", 0.0, 1.0), ("ce_elite_fraction", 1.5, 0.01),
    ("ce_smoothing", 0.0, 1.0), ("ce_smoothing", 1.5, 0.01),
])
def test_each_bound_is_checked_at_its_edge(field, bad, good):
    with pytest.raises(ValueError, match=rf"^{field} must be .*, got {bad}$"):
        LearnerSettings(**{field: bad})
    assert getattr(LearnerSettings(**{field: good}), field) == good


def test_unknown_fields_are_rejected_and_settings_are_frozen():
    with pytest.raises(TypeError):
        LearnerSettings(gama=0.9)
    with pytest.raises(msgspec.ValidationError, match="gama"):
        msgspec.convert({"gama": 0.9}, LearnerSettings)
    with pytest.raises(TypeError):
        LearnerSettings(0.9)  # keyword-only: a positional value cannot land in the wrong field
    with pytest.raises(AttributeError):
        LearnerSettings().gamma = 0.5  # type: ignore[misc]


def test_betas_one_value_or_one_per_neighbouring_pair():
    assert LearnerSettings(beta=3.0).betas(3) == [3.0, 3.0]
    assert LearnerSettings(beta=3.0).betas(1) == []
    assert LearnerSettings(beta=[1, 2]).betas(3) == [1.0, 2.0]
    assert all(type(b) is float for b in LearnerSettings(beta=[1, 2]).betas(3))
    with pytest.raises(ValueError, match="beta lists 2 values; 2 fidelities need 1"):
        LearnerSettings(beta=[1.0, 2.0]).betas(2)


def test_the_action_choice_refuses_a_negative_temperature_itself():
    from mfrl.learner.exploration import ActionChoice

    with pytest.raises(ValueError, match="temperature must be non-negative, got -0.5"):
        ActionChoice(-0.5, 0)
    assert ActionChoice(0.0, 0).temperature == 0.0


def test_profiles_fill_only_unset_keys():
    from mfrl.learner.settings import resolve_profile

    product = {"reward_units": "relative", "beta": 25.0, "temperature": 0.1, "learn_determinism": True,
               "reproduction_tries": 3, "move_up": "settled", "repeat_penalty": 0.01}
    assert resolve_profile({}) == {**product, "profile": "product"}
    assert resolve_profile({}, default="paper") == {"profile": "paper"}
    assert resolve_profile({"profile": "paper", "gamma": 0.9}) == {"profile": "paper", "gamma": 0.9}
    assert resolve_profile({"temperature": 0.0}) == {**product, "temperature": 0.0, "profile": "product",
                                                     "absolute_keys": ["temperature"]}
    assert resolve_profile(3) == 3


def test_a_reward_valued_key_a_product_table_sets_is_in_reward_units():
    """profile = "product" with beta = 100: the profile's temperature stays relative (0.1 of the
    largest |reward|), the table's beta is in reward units (100, as under the paper's profile);
    naming reward_units makes every key follow it."""
    from mfrl.learner.mfrl import MFRLFalsify
    from mfrl.learner.settings import profile_settings
    from mfrl.services.gridworld import GridWorld

    sims = [GridWorld("low"), GridWorld("high")]  # largest |reward|: 50
    mixed = MFRLFalsify(sims, ["low", "high"], profile_settings("product", beta=100.0))
    assert mixed.settings.absolute_keys == ("beta",)
    assert mixed.beta == [100.0 / 50.0] and mixed.choose.temperature == 0.1  # both in units of 50
    relative = MFRLFalsify(sims, ["low", "high"], profile_settings("product", beta=2.0, reward_units="relative"))
    assert relative.beta == [2.0] and relative.settings.absolute_keys == ()
    paper = MFRLFalsify(sims, ["low", "high"], profile_settings("paper", beta=100.0, temperature=5.0))
    assert paper.beta == [100.0] and paper.choose.temperature == 5.0 and paper.unit == 1.0
    with pytest.raises(ValueError, match="absolute_keys"):
        profile_settings("product", absolute_keys=("gamma",))

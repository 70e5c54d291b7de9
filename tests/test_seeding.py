"""Seeds derived from the run's seed: fixed numbers, so a change of derivation shows.

The literal values are numpy's PCG64 seeded by SeedSequence([run seed, stream number]),
drawing integers in [0, 2^63), and SeedSequence([seed, stream, *key]) state word 0 >> 1
(recorded once from numpy itself; the module must keep producing them).
"""
import pytest

from mfrl.learner.seeding import STREAMS, SeedStream, derived_seed


def test_streams_are_numbered_once_each():
    assert STREAMS == {"search": 1, "plausibility": 2, "reset": 3, "baseline": 4, "trial": 5, "explore": 6,
                       "assess": 7, "gallery": 8}


@pytest.mark.parametrize("seed, stream, first, at_4095, at_4096", [
    (0, "search", [8206391887579712274, 5138691512939900390, 7387073252730270943],
     2082221229712536122, 7390541167270240353),
    (42, "plausibility", [2670248824872512213, 8780619867535410633, 858182952382423123],
     9175543590484303546, 1558525423644824585),
    (3, "trial", [1260589761321560119, 8151156062385369228, 8288213549235185705],
     3824319030086946324, 4708082472689519066),
])
def test_seed_stream_known_answers_across_a_block(seed, stream, first, at_4095, at_4096):
    s = SeedStream(seed, stream)
    got = [s.next() for _ in range(4097)]
    assert got[:3] == first
    assert (got[4095], got[4096]) == (at_4095, at_4096)  # the last of the first block, the first of the next
    assert all(type(z) is int and 0 <= z < 2**63 for z in got)


def test_derived_seed_known_answers_and_errors():
    assert derived_seed(7, "plausibility", 2, 0, 0) == 2104098989126602506
    assert derived_seed(0, "search") == 2918264622725855778
    assert derived_seed(5, "baseline", 1, 2, 3) == 108188499094375632
    assert derived_seed(0, "search", 1) != derived_seed(0, "search")
    # SeedSequence ignores trailing zero words: keys of one purpose must have one length
    # (they do: plausibility keys are the state, the action and the draw number)
    assert derived_seed(0, "search", 0) == derived_seed(0, "search")
    with pytest.raises(ValueError, match="^seeds and keys must be non-negative$"):
        derived_seed(-1, "search")
    with pytest.raises(ValueError, match="^seeds and keys must be non-negative$"):
        derived_seed(0, "search", 3, -1)
    assert derived_seed(0, "search", 0) >= 0

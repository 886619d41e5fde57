import numpy as np
import pytest

from core.methods import METHODS, MINING_RULES, Method, choose_boundary, method
from workers.spec import TrialSpec


def test_every_method_is_filed_under_its_name():
    assert all(m.name == name for name, m in METHODS.items())


def test_unknown_method_names_the_known_ones():
    with pytest.raises(ValueError, match="unknown method 'acca'; use one of diverse, anchor, aca"):
        method("acca")


@pytest.mark.parametrize("name", list(METHODS))
def test_a_spec_answers_from_its_method_record(name):
    spec = TrialSpec(
        kind="surrogate", task="surrogate", method=name, N=40, K=0 if name == "diverse" else 4
    )
    assert spec.method_record is METHODS[name]
    assert spec.has_stage2 == (spec.N_probe > 0) == (spec.method_record.mining != "none")


def test_top_k_picks_the_largest_ties_low_and_a_nan_first():
    e, points = np.array([0.1, 0.9, 0.3, 0.9, 0.2]), np.zeros((5, 2))
    assert choose_boundary("top_k", e, points, 3, None).tolist() == [1, 3, 2]
    assert choose_boundary("top_k", e, points, 0, None).tolist() == []
    e[4] = np.nan
    assert choose_boundary("top_k", e, points, 2, None).tolist() == [4, 1]
    with pytest.raises(ValueError, match="k = 6 must be in 0..5"):
        choose_boundary("top_k", e, points, 6, None)


def test_random_mining_draws_k_distinct_probes_from_the_stream_alone():
    e, points = np.arange(20.0), np.zeros((20, 2))
    picked = choose_boundary("random", e, points, 5, np.random.default_rng(3))
    assert len(set(picked.tolist())) == 5
    again = choose_boundary("random", -e, points, 5, np.random.default_rng(3))
    assert again.tolist() == picked.tolist()


def test_every_method_mines_by_a_known_rule():
    assert {m.mining for m in METHODS.values() if m.has_stage2} <= set(MINING_RULES)
    with pytest.raises(ValueError, match="unknown mining rule 'worst'"):
        Method("x", "worst", "lora")

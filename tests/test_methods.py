from typing import get_args

import pytest

from core.methods import METHODS, MethodName, method
from workers.spec import TrialSpec


def test_every_method_name_has_one_record():
    assert list(get_args(MethodName)) == list(METHODS)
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

"""The typed synthesis result: an Enum status, explicit fields, immutable, decided by returning a new one."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from heli_lmi_ros.certify.continuous import certify
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.design.result import USABLE, Status, SynthesisResult
from heli_lmi_ros.pipeline import decide_status


def test_status_is_an_enum_that_reads_as_its_word():
    r = SynthesisResult("certified", "", "certified")
    assert r.status is Status.CERTIFIED and r.status == "certified" and f"{r.status}" == "certified"
    assert json.dumps({"s": r.status}) == '{"s": "certified"}' and r.ok
    assert USABLE == {Status.OPTIMAL, Status.CERTIFIED}
    assert not SynthesisResult(Status.UNCERTIFIED, "x", "certified").ok
    with pytest.raises(ValueError, match="'certifed' is not a valid Status"):
        SynthesisResult("certifed", "", "certified")


def test_a_result_cannot_be_changed_in_place():
    r = SynthesisResult("optimal", "", "paper", report={"a": 1})
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.status = Status.CERTIFIED
    with pytest.raises(TypeError):
        r.report["a"] = 2  # the report is a read-only view
    s = r.reported(b=2)
    assert dict(s.report) == {"a": 1, "b": 2} and dict(r.report) == {"a": 1}


def test_claims_are_the_stated_fields_only():
    r = SynthesisResult("certified", "", "certified", design="tracking", decay_rate=1.0, authority_margin=0.8)
    assert r.claims == {"design": "tracking", "decay_rate": 1.0, "authority_margin": 0.8}
    assert SynthesisResult("certified", "", "certified").claims == {}  # the H-inf SDP states gamma and X instead
    assert SynthesisResult("optimal", "", "lqi", lags=[0.0, 2.0]).lags == (0, 2)


def test_decide_status_returns_a_new_result_and_leaves_its_argument():
    sys = TrackingSystem(
        A_a=np.array([[0.0, 0.0], [-1.0, 0.0]]),
        B1=np.array([[0.0], [1.0]]),
        B2=np.array([[1.0], [0.0]]),
        C=np.eye(2),
        D1=np.zeros((2, 1)),
        D2=np.zeros((2, 1)),
        C_t=np.array([[1.0]]),
        tracked=("x",),
        state_names=("x",),
        input_names=("u",),
    )
    K, L = np.array([[0.5, 0.5]]), np.array([[1.0]])  # eigenvalues 0.25 +- 0.66j: unstable
    given = SynthesisResult("optimal", "", "certified", K=K, L=L, gamma=10.0)
    certs = certify(sys, K, L, np.eye(1), np.array([2.0]), gamma=10.0, arbitrary_references=False)
    decided = decide_status(given, certs)
    assert given.status is Status.OPTIMAL and given.reason == ""
    assert decided.status is Status.UNCERTIFIED and "hurwitz" in decided.reason and decided.K is K

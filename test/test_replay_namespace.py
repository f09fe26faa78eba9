"""Replay of a vehicle in another namespace: a bag of /heli2/... topics replays as its /heli twin does."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from heli_lmi_ros import topics
from heli_lmi_ros.bag.recording import BagError, BagWriter, read_bag
from heli_lmi_ros.bag.replay import replay
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop


def test_a_namespaced_bag_replays_like_the_default_one(certified, model, tmp_path):
    design, gains, certs = certified
    run_closed_loop(validate({"duration": 2.0}), tmp_path / "heli", design, (gains, certs))
    specs = {t.name: replace(t, relative=t.name_in("heli2")) for t in topics.RUN_TOPICS}
    with BagWriter(tmp_path / "heli2", specs.values()) as bag:
        for topic, msgs in read_bag(tmp_path / "heli").items():
            for t, msg in msgs:
                bag.write(specs[topic].name, msg, t)
    assert "/heli2/cmd" in read_bag(tmp_path / "heli2")
    args = (model, 100.0, 0.1, 0.1, np.zeros(4))
    ref, ns = replay(tmp_path / "heli", *args), replay(tmp_path / "heli2", *args, namespace="heli2")
    assert ns == ref and ns.commands == 201 and ns.max_abs_diff == 0.0
    with pytest.raises(BagError, match="/heli/gains"):
        replay(tmp_path / "heli2", *args)  # the default namespace's topics are not there

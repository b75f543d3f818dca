"""A posterior built with the damage_chain prior gets the chain's joint prior density."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.priors.damage_chain import DamageChain, DamageChainPriorSet
from vbi_bayes.simulation import simulate

SPEC = "damage_chain:0.1:0.01:0.5:1.2:0.75"


@pytest.mark.slow  # a simulated pass and its inverse problem: ~10 s on a loaded machine
def test_build_posterior_joins_the_damage_chain_columns():
    model = load_model("paper2021", ["bridge.n_elements=4"])
    ds = simulate(model, warn=False).to_dataset(
        dataclasses.replace(model.measurement, noise_percent=0.01)
    )
    free = ("EI_1", "EI_2", "EI_3", "EI_4")
    settings = InferenceSettings(free=free, priors=dict.fromkeys(free, SPEC))
    post = build_posterior(ds, model, settings)
    assert isinstance(post.priors, DamageChainPriorSet)
    chain = DamageChain(0.1, 0.01, 0.5, 1.2, 0.75)
    theta = np.array([[1.0, 0.8, 0.8, 1.0], [0.8, 1.0, 0.8, 1.0]])
    lp = post.priors.logpdf(theta)
    np.testing.assert_allclose(lp, chain.joint_logpdf(theta), rtol=1e-12)
    # a contiguous zone is a-priori likelier than the same two elements apart: independent
    # elements give both the same density; the chain about P(0110) / P(1010) = 6.9 times more
    # (less the paths that call an element at h = 1 damaged: 6.1 exactly)
    assert lp[0] - lp[1] > np.log(6.0)
    with pytest.raises(ConfigError, match="no prior transform"):
        post.priors.ppf(np.full((1, 4), 0.5))

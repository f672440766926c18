"""The whole view in one URL parameter: round trip and clear refusals."""

import numpy as np
import pytest

import engine
from app.server.sharing import ShareError, decode_view, encode_view


def test_round_trip_restores_scenario_layout_and_gammas():
    sc = engine.presets.paper_gamma_comparison(gamma=0.7, n_paths=33, noise_scale=0.4)
    pos = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 6, sc.n_agents)])
    token = encode_view(sc, positions=pos, compare_gammas="0, 0.25, 1")
    assert token.isascii() and "=" not in token and "+" not in token and "/" not in token
    back, back_pos, gammas = decode_view(token)
    assert back == sc
    np.testing.assert_allclose(back_pos, pos, atol=1e-3)
    assert gammas == "0, 0.25, 1"


def test_token_is_compact():
    token = encode_view(engine.presets.paper_directed())
    assert len(token) < 1000


@pytest.mark.parametrize("bad", ["", "abc", "%%%", encode_view(engine.Scenario())[:-12]])
def test_damaged_tokens_are_refused_with_a_message(bad):
    with pytest.raises(ShareError):
        decode_view(bad)


def test_positions_of_the_wrong_size_are_dropped():
    sc = engine.presets.paper_directed()
    token = encode_view(sc, positions=np.zeros((3, 2)))
    _sc, pos, _g = decode_view(token)
    assert pos is None

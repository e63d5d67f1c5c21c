"""The samples-per-insert rate limiter: both directions held, never both sides blocked."""

import numpy as np
import pytest

from agents.config import MADDPGConfig
from agents.run_config import MADDPGTeam, RunConfig, ScriptedTeam
from services.runtime.rate_limit import RateLimiter, TeamRate, team_rates

pytestmark = pytest.mark.in_process


def test_no_samples_before_warm_up_and_inserts_free_until_then():
    lim = RateLimiter({"red": TeamRate(spi=2.0, min_size=100, error_buffer=64)})
    assert not lim.can_sample("red", 32)
    for _ in range(10):
        assert lim.can_insert()
        lim.record_insert(10)
    assert lim.can_sample("red", 32)


@pytest.mark.parametrize("chunk", [1, 16, 200])
def test_random_interleaving_holds_the_ratio_in_both_directions(chunk):
    rate = TeamRate(spi=2.56, min_size=512, error_buffer=2 * max(512, chunk * 2.56))
    lim = RateLimiter({"red": rate, "blue": TeamRate(0.5, 256, 1024)})
    rng = np.random.default_rng(0)
    for _ in range(60_000 if chunk == 1 else 20_000):
        options = [("insert", None)] if lim.can_insert() else []
        options += [("sample", t) for t in ("red", "blue") if lim.can_sample(t, 512)]
        assert options, "workers and learners both blocked"
        kind, team = options[rng.integers(len(options))]
        if kind == "insert":
            lim.record_insert(chunk)
        else:
            lim.record_sample(team, 512)
        for t, r in lim.teams.items():
            if lim.inserted >= r.min_size:
                # Learners never run ahead by more than the buffer, nor behind by more than
                # the buffer plus the last chunk.
                assert -r.error_buffer <= lim.lag(t) <= r.error_buffer + chunk * r.spi + 1e-9
    for t, r in lim.teams.items():
        after = lim.inserted - r.min_size
        assert after > 10 * r.error_buffer / r.spi  # long enough for the ratio to mean something
        assert abs(lim.ratio(t) - r.spi) <= (r.error_buffer + chunk * r.spi) / after


def test_rates_come_from_the_learner_cadence_and_skip_fixed_teams():
    lc = MADDPGConfig(batch_size=512, update_every=200, updates_per_round=2, warmup_steps=100)
    run = RunConfig(red=MADDPGTeam(config=lc), blue=ScriptedTeam(name="greedy"))
    rates = team_rates(run)
    assert list(rates) == ["red"]
    assert rates["red"].spi == pytest.approx(512 * 2 / 200)
    assert rates["red"].min_size == 512  # at least one batch
    assert rates["red"].error_buffer == pytest.approx(2 * 512 * 2)  # two learning rounds


def test_bad_rates_are_refused():
    with pytest.raises(ValueError, match="spi must be > 0"):
        TeamRate(0.0, 10, 10)
    with pytest.raises(ValueError, match="min_size must be >= 1"):
        TeamRate(1.0, 0, 10)

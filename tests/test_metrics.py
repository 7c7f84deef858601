"""Per-episode metrics on hand-made |e| trajectories (docs/task.md, evaluation).

T = 10 steps of dt = 0.1 s (duration 1.0 s); arrays have T+1 samples, t_k = k dt.
Zone: |e| <= 0.02 m (CONT, CLIT); success: |e_T| < 0.01 m and no early termination.
CONT = (last index outside the zone + 1) dt; CLIT = first index inside the zone times dt.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbeam_mjx.config import EvalConfig
from ballbeam_mjx.evaluate import episode_metrics, summarize

DT = 0.1
DURATION = 1.0


def metrics(abs_e, done=None):
    abs_e = np.asarray(abs_e, np.float32)
    assert abs_e.shape == (11,)
    done = np.zeros(abs_e.shape, bool) if done is None else np.asarray(done, bool)
    return {k: float(v) for k, v in episode_metrics(abs_e, done, DT, EvalConfig()).items()}


def check(out, SR, SE_mm, CONT_s, CLIT_s, FR):
    assert out["SR"] == SR
    assert out["FR"] == FR
    assert out["SE_mm"] == pytest.approx(SE_mm, rel=1e-5)
    assert out["CONT_s"] == pytest.approx(CONT_s, abs=1e-6)
    assert out["CLIT_s"] == pytest.approx(CLIT_s, abs=1e-6)


def test_settles_and_stays():
    #       k: 0    1     2     3     4      5     6      7      8      9      10
    out = metrics([0.1, 0.08, 0.05, 0.03, 0.015, 0.01, 0.005, 0.004, 0.003, 0.002, 0.001])
    # first inside at k=4 and never out again: CONT = CLIT = 0.4 s
    check(out, SR=1.0, SE_mm=1.0, CONT_s=0.4, CLIT_s=0.4, FR=0.0)


def test_inside_from_the_start():
    out = metrics([0.015, 0.01, 0.008, 0.006, 0.005, 0.004, 0.003, 0.002, 0.002, 0.001, 0.0005])
    check(out, SR=1.0, SE_mm=0.5, CONT_s=0.0, CLIT_s=0.0, FR=0.0)


def test_never_settles():
    out = metrics([0.3, 0.25, 0.2, 0.15, 0.1, 0.08, 0.06, 0.05, 0.04, 0.035, 0.03])
    check(out, SR=0.0, SE_mm=30.0, CONT_s=DURATION, CLIT_s=DURATION, FR=0.0)


def test_enters_leaves_and_reenters_the_zone():
    #       k: 0    1     2      3     4     5      6     7      8      9      10
    out = metrics([0.1, 0.05, 0.015, 0.03, 0.04, 0.018, 0.01, 0.008, 0.006, 0.004, 0.005])
    # CLIT: first entry k=2; CONT: last exit at k=4, so from k=5 on
    check(out, SR=1.0, SE_mm=5.0, CONT_s=0.5, CLIT_s=0.2, FR=0.0)


def test_leaves_the_zone_at_the_last_sample():
    out = metrics([0.1, 0.05, 0.015, 0.01, 0.01, 0.01, 0.01, 0.01, 0.012, 0.018, 0.025])
    check(out, SR=0.0, SE_mm=25.0, CONT_s=DURATION, CLIT_s=0.2, FR=0.0)


def test_in_the_settle_zone_but_not_a_success():
    #       k: 0    1     2     3      4      5      6      7      8      9      10
    out = metrics([0.1, 0.05, 0.03, 0.019, 0.018, 0.017, 0.016, 0.015, 0.015, 0.015, 0.015])
    check(out, SR=0.0, SE_mm=15.0, CONT_s=0.3, CLIT_s=0.3, FR=0.0)


def test_success_threshold_is_strict_and_settle_zone_inclusive():
    # 0.0125 at the end: outside the 1 cm success band, inside the 2 cm zone
    out = metrics([0.05] * 5 + [0.0125] * 6)
    check(out, SR=0.0, SE_mm=12.5, CONT_s=0.5, CLIT_s=0.5, FR=0.0)
    out = metrics([0.05] * 5 + [0.0099] * 6)
    assert out["SR"] == 1.0


def test_at_the_thresholds_exactly():
    """|e_T| equal to the success tolerance is not a success (strict); |e| equal to the
    settle tolerance is inside the zone (inclusive). The values the float32 rollout holds."""
    cfg = EvalConfig()
    at_success = metrics([0.05] * 5 + [cfg.success_tol] * 6)
    check(at_success, SR=0.0, SE_mm=1000 * cfg.success_tol, CONT_s=0.5, CLIT_s=0.5, FR=0.0)
    at_zone = metrics([0.05] * 5 + [cfg.settle_tol] * 6)
    check(at_zone, SR=0.0, SE_mm=1000 * cfg.settle_tol, CONT_s=0.5, CLIT_s=0.5, FR=0.0)


def test_early_termination_frozen_like_rollout():
    """The ball leaves the beam at k=4; the rollout freezes the state from then on."""
    abs_e = [0.3, 0.35, 0.4, 0.45, 0.52] + [0.52] * 6
    done = [False] * 4 + [True] * 7
    check(metrics(abs_e, done), SR=0.0, SE_mm=520.0, CONT_s=DURATION, CLIT_s=DURATION, FR=1.0)


def test_termination_near_the_goal_is_a_failure():
    """In the zone (even within 1 cm) when the beam angle limit ends the episode at k=5:
    FR = 1, SR = 0, CONT = duration (out of the zone from termination), CLIT kept."""
    abs_e = [0.1, 0.05, 0.01, 0.005, 0.004] + [0.006] * 6
    done = [False] * 5 + [True] * 6
    check(metrics(abs_e, done), SR=0.0, SE_mm=6.0, CONT_s=DURATION, CLIT_s=0.2, FR=1.0)


def test_early_termination_se_is_taken_at_termination():
    """A trajectory recorded past termination (env.step does not freeze): SE must still
    be |e| at termination (docs/task.md: 'at termination for terminated ones')."""
    abs_e = [0.3, 0.35, 0.4, 0.45, 0.52, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1]
    done = [False] * 4 + [True] * 7
    check(metrics(abs_e, done), SR=0.0, SE_mm=520.0, CONT_s=DURATION, CLIT_s=DURATION, FR=1.0)


def test_terminated_episode_stays_out_of_the_zone():
    """env.step's `done` is per step (|theta| can fall back under theta_max); a terminated
    episode 'counts as out of the zone from its termination on' (evaluate.py docstring)."""
    abs_e = [0.1, 0.05, 0.01, 0.005, 0.004, 0.006, 0.001, 0.001, 0.001, 0.001, 0.001]
    done = [False] * 5 + [True] + [False] * 5
    check(metrics(abs_e, done), SR=0.0, SE_mm=6.0, CONT_s=DURATION, CLIT_s=0.2, FR=1.0)


def test_summarize_reports_percent_for_rates():
    per = [
        metrics([0.1, 0.08, 0.05, 0.03, 0.015, 0.01, 0.005, 0.004, 0.003, 0.002, 0.001]),
        metrics([0.3, 0.25, 0.2, 0.15, 0.1, 0.08, 0.06, 0.05, 0.04, 0.035, 0.03]),
        metrics([0.3, 0.35, 0.4, 0.45, 0.52] + [0.52] * 6, [False] * 4 + [True] * 7),
        metrics([0.1, 0.05, 0.03, 0.019, 0.018, 0.017, 0.016, 0.015, 0.015, 0.015, 0.015]),
    ]
    batch = {k: np.array([p[k] for p in per]) for k in per[0]}
    s = summarize(batch)
    assert set(s) == {"SR", "SE_mm", "CONT_s", "CLIT_s", "FR"}
    assert s["SR"] == pytest.approx(25.0)
    assert s["FR"] == pytest.approx(25.0)
    assert s["SE_mm"] == pytest.approx((1.0 + 30.0 + 520.0 + 15.0) / 4, rel=1e-5)
    assert s["CONT_s"] == pytest.approx((0.4 + 1.0 + 1.0 + 0.3) / 4, rel=1e-5)
    assert s["CLIT_s"] == pytest.approx((0.4 + 1.0 + 1.0 + 0.3) / 4, rel=1e-5)
    assert all(isinstance(v, float) for v in s.values())


# ---- intervals (results.py) --------------------------------------------------------------
def test_t_interval_covers_95_percent_at_five_seeds_and_the_bootstrap_does_not():
    """2,000 repetitions of 5 normal samples: the t-interval of the mean covers the true
    mean 95 +- 2% of the time; the percentile bootstrap over the 5 values covers clearly
    less (what the tables used before)."""
    from ballbeam_mjx import results
    rng = np.random.default_rng(7)
    samples = rng.normal(3.0, 2.0, (2000, 5))
    covered = lambda ci: ci[0] <= 3.0 <= ci[1]
    t_cov = np.mean([covered(results.t_interval(x)) for x in samples])
    boot_cov = np.mean([covered(results.percentile_bootstrap(x, resamples=400)) for x in samples[:500]])
    assert 0.93 <= t_cov <= 0.97, t_cov
    assert boot_cov < 0.9, boot_cov
    one = results.stat([4.0])
    assert one["ci95"] == [4.0, 4.0] and one["std"] == 0.0
    assert results.stat([11.0, 12.0, 13.0])["ci95"] == results.t_interval([11.0, 12.0, 13.0])
    # within the metric's range: a rate's interval stops at 100%, others at 0
    assert results.stat([99.0, 100.0, 100.0], key="SR")["ci95"][1] == 100.0
    assert results.stat([0.1, 0.2, 3.0], key="SE_mm")["ci95"][0] == 0.0


def test_episode_intervals_cover_their_rate_and_mean():
    """One run's intervals over its episodes: Wilson's for a rate covers the true rate
    about 95% of the time at 1000 episodes, at a middling rate and at the edge (where
    an interval of zero width would never cover); the bootstrap of a mean likewise."""
    from ballbeam_mjx import results
    rng = np.random.default_rng(3)
    for p in (0.5, 0.995):
        hits = [lo <= 100 * p <= hi for lo, hi in
                (results.episode_interval("SR", rng.random(1000) < p) for _ in range(400))]
        assert 0.92 <= np.mean(hits) <= 0.98, (p, np.mean(hits))
    lo, hi = results.wilson(1000, 1000)
    assert hi == 100.0 and lo < 100.0
    hits = [lo <= 2.0 <= hi for lo, hi in
            (results.episode_interval("CONT_s", rng.exponential(2.0, 1000)) for _ in range(200))]
    assert 0.9 <= np.mean(hits) <= 0.99, np.mean(hits)


def test_a_row_carries_episode_intervals_and_its_evaluation_seed_spread():
    from ballbeam_mjx import results
    ep = {"SR": np.r_[np.ones(90), np.zeros(10)], "SE_mm": np.linspace(1, 3, 100),
          "CONT_s": np.full(100, 2.0), "CLIT_s": np.full(100, 1.0), "FR": np.zeros(100)}
    summary = {k: (100 * v.mean() if k in ("SR", "FR") else v.mean()) for k, v in ep.items()}
    row = results.make_row("PID, v_max 0.3", "pid", "pid", 0.3, [0], [summary], episodes=[ep],
                           spread={12346: dict(summary, SR=80.0), 12347: dict(summary, SR=95.0)})
    assert row["SR"]["ci95"] == results.wilson(90, 100) == row["SR"]["per_seed_ci95"][0]
    assert row["SR"]["ci95"][0] < 90.0 < row["SR"]["ci95"][1]
    assert row["SR"]["eval_seed_spread"] == [80.0, 95.0] and row["spread_eval_seeds"] == [12346, 12347]
    assert row["CONT_s"]["ci95"] == [2.0, 2.0]

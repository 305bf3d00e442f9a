"""PID tuning ranking (rfgun_ros.control.tuning): admissibility by the noise run's RMS and,
optionally, its valve travel; then the step run's peak."""
import math

from rfgun_ros.control.pid import PidGains
from rfgun_ros.control.tuning import admissible, rank_trials, PidTrial


def trial(kp, peak, noise_rms, noise_travel):
    return PidTrial(PidGains(kp_per_K=kp, ti_s=10.0, td_s=0.0), peak, 1.0, noise_rms, math.nan, noise_travel)


def test_tuning_travel_limit_changes_the_winner():
    fast = trial(1.5, 6.6, 0.94, 32.0)        # low peak, but much valve motion on noise alone
    calm = trial(0.5, 9.0, 0.50, 4.0)
    noisy = trial(3.0, 5.0, 1.30, 60.0)       # lowest peak, fails the RMS limit
    trials = [noisy, calm, fast]
    assert rank_trials(trials) == [fast, calm, noisy]
    assert rank_trials(trials, max_noise_travel=8.0) == [calm, noisy, fast]
    assert admissible(fast) and not admissible(fast, max_noise_travel=8.0)
    assert not admissible(noisy, max_noise_travel=100.0)
    assert admissible(calm, max_noise_rms_mK=0.5, max_noise_travel=4.0)     # limits are inclusive

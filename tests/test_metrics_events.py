"""Tests of the consensus hypoglycaemia events (SPEC section 6, apsim.metrics.hypo_events).

Rule (Danne 2017 / Battelino 2019): an event begins with >= 15 consecutive minutes below the
threshold (strict) and ends with >= 15 consecutive minutes at or above it; one sample per
minute. Traces are built from blocks of (glucose mg/dL, minutes) on a 108 mg/dL baseline.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apsim.metrics import episode_metrics, hypo_events, summary

BASE = 108.0


def trace(*blocks: tuple[float, int], lead: int = 30, tail: int = 30) -> np.ndarray:
    """One episode, shape (1, n): ``lead`` minutes at 108, the blocks, ``tail`` at 108."""
    parts = [np.full(lead, BASE)]
    parts += [np.full(minutes, value) for value, minutes in blocks]
    parts.append(np.full(tail, BASE))
    return np.concatenate(parts)[None, :]


def events(bg: np.ndarray, threshold: float = 70.0, min_minutes: int = 15) -> list[int]:
    return hypo_events(bg, threshold, min_minutes).tolist()


def reference_events(episode: list[float], threshold: float, min_minutes: int = 15) -> int:
    """The rule as a plain minute-by-minute state machine, for one episode.

    Count consecutive minutes below (g < threshold) and at/above (g >= threshold). Outside
    an event, the minute the below count reaches ``min_minutes`` starts an event (counted);
    inside an event, the minute the at/above count reaches ``min_minutes`` ends it.
    """
    count = 0
    in_event = False
    minutes_below = 0
    minutes_above = 0
    for g in episode:
        if g < threshold:
            minutes_below += 1
            minutes_above = 0
        else:
            minutes_above += 1
            minutes_below = 0
        if not in_event and minutes_below >= min_minutes:
            in_event = True
            count += 1
        elif in_event and minutes_above >= min_minutes:
            in_event = False
    return count


# --------------------------------------------------------------------------- duration


@pytest.mark.parametrize(("threshold", "low"), [(70.0, 60.0), (54.0, 50.0)])
def test_low_of_exactly_15_minutes_counts_and_14_does_not(threshold, low):
    # 15 consecutive minutes below is an event; 14 is not, at either level.
    assert events(trace((low, 15)), threshold) == [1]
    assert events(trace((low, 14)), threshold) == [0]


def test_threshold_is_strict_and_recovery_is_at_or_above():
    # Exactly 70 is not below 70: an hour at 70 is no event; 69.99 for 15 min is one.
    assert events(trace((70.0, 60))) == [0]
    assert events(trace((69.99, 15))) == [1]
    # Exactly 70 counts as recovery: 15 min at 70 between two 20-min lows splits them.
    assert events(trace((60.0, 20), (70.0, 15), (60.0, 20))) == [2]
    # Exactly 54 likewise for level 2.
    assert events(trace((50.0, 20), (54.0, 15), (50.0, 20)), 54.0) == [2]


def test_below_time_is_not_added_across_runs():
    # 10 below, 5 above, 10 below: 20 min below in total but never 15 consecutive -> none.
    assert events(trace((60.0, 10), (100.0, 5), (60.0, 10))) == [0]
    # Neither is a long train of short dips: 12 dips of 14 min, 1-min recoveries -> none.
    assert events(trace(*[(60.0, 14), (100.0, 1)] * 12)) == [0]
    # ... until one dip lasts 15: 10 below, 5 above, 15 below -> one event.
    assert events(trace((60.0, 10), (100.0, 5), (60.0, 15))) == [1]


# --------------------------------------------------------------------------- recovery


@pytest.mark.parametrize(("recovery", "expected"), [(1, 1), (10, 1), (14, 1), (15, 2), (40, 2)])
def test_recovery_shorter_than_15_minutes_joins_two_lows(recovery, expected):
    # Two 20-min lows at 60 with a recovery at 100 between them: a recovery of < 15 min
    # leaves one event; 15 min or more ends it, so the second low is a new event.
    assert events(trace((60.0, 20), (100.0, recovery), (60.0, 20))) == [expected]


def test_short_dips_neither_extend_nor_start_events():
    # One event: 20 low, 10 up, a 5-min dip, 10 up, 20 low. The recoveries (10 and 10 min)
    # are each < 15, so the event never ends, although 25 min pass between the long lows.
    assert events(trace((60.0, 20), (100.0, 10), (60.0, 5), (100.0, 10), (60.0, 20))) == [1]
    # After a 15-min recovery has ended the event, a 14-min low starts nothing.
    assert events(trace((60.0, 20), (100.0, 15), (60.0, 14))) == [1]
    # A short dip before the long low does not start it early, nor count on its own.
    assert events(trace((60.0, 14), (100.0, 20), (60.0, 15))) == [1]


def test_three_lows_counted_by_their_recoveries():
    # Lows of 15, 30, 15 min; recoveries of 15 (splits) then 14 (joins) -> 2 events.
    blocks = [(60.0, 15), (100.0, 15), (60.0, 30), (100.0, 14), (60.0, 15)]
    assert events(trace(*blocks)) == [2]
    # Recoveries of 14 then 15 -> also 2; of 15 and 15 -> 3; of 14 and 14 -> 1.
    assert events(trace((60.0, 15), (100.0, 14), (60.0, 30), (100.0, 15), (60.0, 15))) == [2]
    assert events(trace((60.0, 15), (100.0, 15), (60.0, 30), (100.0, 15), (60.0, 15))) == [3]
    assert events(trace((60.0, 15), (100.0, 14), (60.0, 30), (100.0, 14), (60.0, 15))) == [1]


# --------------------------------------------------------------------------- levels


def test_level_2_low_is_also_a_level_1_event():
    # 10 min at 65, 20 min at 45, 10 min at 65: one 40-min low below 70, within it 20 min
    # below 54 -> hypo70 = 1 (it includes the level-2 part), hypo54 = 1.
    bg = trace((65.0, 10), (45.0, 20), (65.0, 10))
    m = episode_metrics(bg, np.zeros_like(bg), np.zeros_like(bg))
    assert m["hypo70_events"].tolist() == [1]
    assert m["hypo54_events"].tolist() == [1]
    # A low straight to 45 for 15 min is one event of each level; 60 for 15 only level 1.
    both = np.vstack([trace((45.0, 15)), trace((60.0, 15))])
    m = episode_metrics(both, np.zeros_like(both), np.zeros_like(both))
    assert m["hypo70_events"].tolist() == [1, 1]
    assert m["hypo54_events"].tolist() == [1, 0]


def test_one_level_1_event_can_hold_two_level_2_events():
    # 20 at 45, 15 at 60, 20 at 45: 15 min at or above 54 ends the level-2 event, but the
    # glucose never leaves < 70, so level 1 counts a single event -> hypo54 > hypo70.
    bg = trace((45.0, 20), (60.0, 15), (45.0, 20))
    assert events(bg, 70.0) == [1]
    assert events(bg, 54.0) == [2]


# --------------------------------------------------------------------------- edges


def test_low_at_the_very_end_of_the_episode():
    # A low still going on at the last minute counts once it has lasted 15 min.
    assert events(trace((60.0, 15), tail=0)) == [1]
    assert events(trace((60.0, 14), tail=0)) == [0]
    # An event whose recovery is cut short by the end of the episode still counts once.
    assert events(trace((60.0, 20), (100.0, 5), tail=0)) == [1]
    # A whole episode below (nothing assumed before minute 0) is one event.
    assert events(np.full((1, 2160), 60.0)) == [1]
    assert events(np.full((1, 14), 60.0)) == [0]


def test_episodes_are_counted_independently():
    # Runs do not carry over from one episode into the next (the arrays are flattened
    # internally): episode 0 ends with 10 min low, episode 1 starts with 10 min low.
    ends_low = np.concatenate([np.full(50, BASE), np.full(10, 60.0)])
    starts_low = np.concatenate([np.full(10, 60.0), np.full(50, BASE)])
    assert events(np.vstack([ends_low, starts_low])) == [0, 0]
    # Episode 0 ends inside an event; episode 1 has a 5-min recovery then a low: in its
    # own episode that low is a new event, not the continuation of episode 0's.
    ends_in_event = np.concatenate([np.full(40, BASE), np.full(20, 60.0)])
    low_after_5 = np.concatenate([np.full(5, BASE), np.full(20, 60.0), np.full(35, BASE)])
    assert events(np.vstack([ends_in_event, low_after_5])) == [1, 1]
    assert events(np.vstack([ends_in_event, np.full(60, BASE), ends_in_event])) == [1, 0, 1]


def test_min_minutes_sets_both_the_start_and_the_end():
    # With min_minutes = 5: a 5-min low is an event, and a 5-min recovery splits two lows.
    bg = trace((60.0, 5), (100.0, 5), (60.0, 5))
    assert events(bg, min_minutes=5) == [2]
    assert events(trace((60.0, 5), (100.0, 4), (60.0, 5)), min_minutes=5) == [1]
    assert events(bg) == [0]  # the default 15 sees no event at all
    assert events(trace((60.0, 1)), min_minutes=1) == [1]


def test_result_is_int64_per_episode():
    counts = hypo_events(np.full((4, 30), BASE), 70.0)
    assert counts.dtype == np.int64
    assert counts.shape == (4,)
    assert counts.tolist() == [0, 0, 0, 0]


@pytest.mark.parametrize(
    ("bg", "threshold", "min_minutes", "message"),
    [
        (np.full(30, BASE), 70.0, 15, "2-D"),
        (np.array([[BASE, np.nan]]), 70.0, 15, "finite"),
        (np.array([[BASE, 0.0]]), 70.0, 15, "> 0"),
        (np.full((1, 30), BASE), np.nan, 15, "threshold"),
        (np.full((1, 30), BASE), 0.0, 15, "threshold"),
        (np.full((1, 30), BASE), 70.0, 0, "min_minutes"),
        (np.full((1, 30), BASE), 70.0, 1.5, "min_minutes"),
        (np.full((1, 30), BASE), 70.0, True, "min_minutes"),
    ],
)
def test_invalid_input_raises_value_error(bg, threshold, min_minutes, message):
    with pytest.raises(ValueError, match=message):
        hypo_events(bg, threshold, min_minutes)


# --------------------------------------------------------------------------- summary


def test_episode_metrics_and_summary_count_events():
    # Episode 0: two level-1 events (15-min recovery), one of which goes below 54.
    # Episode 1: no event. Episode 2: one level-1 event holding two level-2 events.
    # Sums: hypo70 = 2 + 0 + 1 = 3, hypo54 = 1 + 0 + 2 = 3; severe episodes: 0 and 2.
    n = 200
    bg = np.full((3, n), BASE)
    bg[0, 20:40] = 60.0
    bg[0, 55:75] = 50.0  # 15 min at 108 before it
    bg[2, 20:40] = 45.0
    bg[2, 40:55] = 60.0
    bg[2, 55:75] = 45.0
    zeros = np.zeros_like(bg)
    m = episode_metrics(bg, zeros, zeros)
    assert m["hypo70_events"].tolist() == [2, 0, 1]
    assert m["hypo54_events"].tolist() == [1, 0, 2]
    s = summary(bg, zeros, zeros)
    assert s["hypo70_events"] == 3 and type(s["hypo70_events"]) is int
    assert s["hypo54_events"] == 3 and type(s["hypo54_events"]) is int
    assert s["severe_hypo_episodes"] == 2
    keys = list(s)
    assert keys.index("hypo70_events") == keys.index("severe_hypo_episodes") + 1
    assert keys.index("hypo54_events") == keys.index("severe_hypo_episodes") + 2


# --------------------------------------------------------------------------- reference


def _block_traces(rng: np.random.Generator, n_episodes: int, n_minutes: int) -> np.ndarray:
    """Random traces of blocks 1-40 min long at levels on and around both thresholds."""
    levels = np.array([40.0, 53.9, 54.0, 60.0, 69.9, 70.0, 100.0, 200.0])
    out = np.empty((n_episodes, n_minutes))
    for k in range(n_episodes):
        minutes = 0
        while minutes < n_minutes:
            length = int(rng.integers(1, 41))
            out[k, minutes : minutes + length] = rng.choice(levels)
            minutes += length
    return out


def _random_walk_traces(rng: np.random.Generator, n_episodes: int, n_minutes: int) -> np.ndarray:
    """Smooth random walks from 108 mg/dL, clipped to 30..400, that cross 70 and 54."""
    steps = rng.normal(0.0, 2.5, size=(n_episodes, n_minutes))
    steps[:, 0] = 0.0
    return np.clip(BASE + np.cumsum(steps, axis=1) - 0.02 * np.arange(n_minutes), 30.0, 400.0)


@pytest.mark.parametrize("make", [_block_traces, _random_walk_traces])
def test_matches_the_reference_on_random_evaluation_sized_traces(make):
    # 100 episodes x 2160 minutes, the size of an evaluation, at both levels.
    bg = make(np.random.default_rng(20240601), 100, 2160)
    for threshold in (70.0, 54.0):
        expected = [reference_events(list(episode), threshold) for episode in bg]
        assert hypo_events(bg, threshold).tolist() == expected
    # The traces do exercise the rule: many events, and several per episode.
    counts = hypo_events(bg, 70.0)
    assert counts.sum() > 100 and counts.max() >= 2


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.lists(
            st.tuples(st.sampled_from([45.0, 54.0, 60.0, 70.0, 108.0]), st.integers(1, 35)),
            min_size=1,
            max_size=12,
        ),
        min_size=1,
        max_size=4,
    ),
    st.sampled_from([70.0, 54.0]),
    st.integers(1, 20),
)
def test_matches_the_reference_on_generated_blocks(episodes, threshold, min_minutes):
    # Episodes of equal length: each is its blocks, padded at the end with 108 mg/dL.
    flat = [np.concatenate([np.full(n, v) for v, n in blocks]) for blocks in episodes]
    n_minutes = max(len(f) for f in flat)
    bg = np.vstack([np.pad(f, (0, n_minutes - len(f)), constant_values=BASE) for f in flat])
    expected = [reference_events(list(row), threshold, min_minutes) for row in bg]
    assert hypo_events(bg, threshold, min_minutes).tolist() == expected

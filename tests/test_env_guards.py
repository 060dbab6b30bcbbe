"""The env refuses hostile input before it reaches PyBullet (issue 19, items 2 and 9).

A NaN, inf or None action, a wrongly shaped one, a step before reset, or a bad hardware / task
index raises a clear error and changes nothing: the next reset and valid steps give the same
observations as a fresh env with the same seed. Huge finite actions are clipped like any other.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bullet_transfer  # noqa: F401  (registers the env)
from bullet_transfer.config import load_config
from bullet_transfer.envs import ENV_ID
from bullet_transfer.envs.gym_env import NavEnv, NavVectorEnv
from bullet_transfer.envs.nav_batch import NavBatch

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
PROBE_STEPS = 6
PROBE_ACTIONS = np.random.default_rng(7).uniform(-1, 1, (PROBE_STEPS, 2))

NON_FINITE = st.sampled_from([np.nan, np.inf, -np.inf])
FINITE = st.floats(allow_nan=False, allow_infinity=False)  # up to +-1.8e308: clipped to [-1, 1]
HUGE = st.sampled_from([1e30, -1e30, 1e308, -1e308, float(np.finfo(np.float32).max), 1e-300])
VALID = st.tuples(st.one_of(FINITE, HUGE), st.one_of(FINITE, HUGE)).map(list)
HOSTILE = st.one_of(
    st.tuples(NON_FINITE, st.one_of(FINITE, NON_FINITE)).map(list),  # NaN / inf first
    st.tuples(FINITE, NON_FINITE).map(list),                          # ... or second
    st.sampled_from([None, [None, None], [0.0, None], "ab", ["x", 1.0], [10**400, 0.0], {}, [[0.0, 0.0]],
                     [0.0], [0.0, 0.0, 0.0], np.zeros((2, 2)), np.zeros(0), [[0.0], [0.0]]]),
    st.lists(FINITE, max_size=5).filter(lambda a: len(a) != 2),      # wrong length
)
SEEDS = st.integers(0, 2**63)
OPS = st.lists(st.one_of(st.tuples(st.just("valid"), VALID), st.tuples(st.just("hostile"), HOSTILE),
                         st.tuples(st.just("reset"), SEEDS)), max_size=12)


def _probe(env, seed: int) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in PROBE_ACTIONS:
        out.append(env.step(a.astype(np.float32))[0])
    return np.stack(out)


@pytest.fixture(scope="module", params=[("smoke", "shifted"), ("mixed", "diff1")], ids=["holonomic", "differential"])
def env_pair(request):
    """(env fuzzed across examples, its config and hardware): a poisoned env would stay poisoned."""
    config, hardware = request.param
    env = NavEnv(load_config(config), task=1, hardware=hardware)
    yield env, config, hardware
    env.close()


def _state(env: NavEnv) -> tuple[np.ndarray, ...]:
    b = env.unwrapped._batch
    return b.observation(), b.true_pose.copy(), b.reading.copy(), b.t.copy()


@FUZZ
@given(ops=OPS, seed=SEEDS)
def test_gym_env_fuzz_never_nan_never_poisoned(env_pair, ops, seed):
    env, config, hardware = env_pair
    for kind, value in ops:
        if kind == "reset":
            obs, _ = env.reset(seed=value)
            assert np.isfinite(obs).all()
        elif kind == "valid":
            if not env._batch.started:
                with pytest.raises(gym.error.ResetNeeded):
                    env.step(value)
                continue
            obs, reward, terminated, truncated, info = env.step(value)
            assert np.isfinite(obs).all() and np.isfinite(reward)
            assert np.isfinite(info["true_position"]).all()
            if truncated:
                env.reset()
        else:
            before = _state(env) if env._batch.started else None
            with pytest.raises((ValueError, gym.error.ResetNeeded)) as exc:
                env.step(value)
            assert "\n" not in str(exc.value)
            if before is not None:
                for a, b in zip(before, _state(env)):
                    np.testing.assert_array_equal(a, b)  # refused before anything changed
    fresh = NavEnv(load_config(config), task=1, hardware=hardware)
    try:
        np.testing.assert_array_equal(_probe(env, seed), _probe(fresh, seed))
    finally:
        fresh.close()


BATCH_HOSTILE = st.one_of(
    # one poisoned slot among valid ones
    st.tuples(st.integers(0, 2), st.tuples(NON_FINITE, FINITE).map(list)).map(lambda t: ("slot", t)),
    st.tuples(st.integers(0, 2), st.just([None, 0.0])).map(lambda t: ("slot", t)),
    st.sampled_from([("whole", None), ("whole", np.zeros(3)), ("whole", np.zeros(6)), ("whole", np.zeros((2, 2))),
                     ("whole", np.zeros((3, 2, 1))), ("whole", np.zeros((1, 3, 2))), ("whole", np.zeros((4, 2))),
                     ("whole", [[0.0, 0.0]] * 3 + [[None, None]]), ("whole", np.full((3, 2), np.nan)),
                     ("whole", "abc"), ("whole", np.full((3, 2), None))]),
)


@pytest.fixture(scope="module")
def batch_pair():
    cfg = load_config("mixed")
    profiles = [cfg.profile(n) for n in ("holo0", "diff1", "holo2")]
    batch = NavBatch(cfg, profiles)
    yield batch, cfg, profiles
    batch.close()


def _batch_probe(batch: NavBatch, seed: int) -> np.ndarray:
    out = [batch.reset([0, 1, 2], seed=seed)]
    for a in PROBE_ACTIONS:
        out.append(batch.step(np.tile(a, (batch.n, 1)))[0])
    return np.stack(out)


@FUZZ
@given(attempts=st.lists(st.one_of(BATCH_HOSTILE, st.tuples(st.just("valid"), st.tuples(VALID, VALID, VALID))),
                         max_size=10), seed=SEEDS)
def test_nav_batch_fuzz_refuses_any_bad_slot_and_stays_clean(batch_pair, attempts, seed):
    batch, cfg, profiles = batch_pair
    if not batch.started:
        with pytest.raises(RuntimeError, match="before reset"):
            batch.step(np.zeros((3, 2)))
        batch.reset([0, 1, 2], seed=seed)
    for kind, value in attempts:
        if kind == "valid":
            obs, reward, truncated, info = batch.step(np.array(value, dtype=np.float64))
            assert np.isfinite(obs).all() and np.isfinite(reward).all()
            if truncated.any():
                batch.reset([0, 1, 2])
            continue
        if kind == "slot":
            slot, row = value
            actions = np.zeros((3, 2), dtype=object)
            actions[slot] = row
        else:
            actions = value
        before = (batch.observation(), batch.true_pose.copy(), batch.t.copy())
        with pytest.raises(ValueError) as exc:
            batch.step(actions)
        assert "\n" not in str(exc.value)
        for a, b in zip(before, (batch.observation(), batch.true_pose, batch.t)):
            np.testing.assert_array_equal(a, b)
    fresh = NavBatch(cfg, profiles)
    try:
        np.testing.assert_array_equal(_batch_probe(batch, seed), _batch_probe(fresh, seed))
    finally:
        fresh.close()


# ----------------------------------------------------------------------------- indices and API order
@pytest.mark.parametrize("kwargs,message", [
    ({"hardware": -1}, r"hardware index -1 out of range \[0, 2\]"),
    ({"hardware": 3}, r"hardware index 3 out of range \[0, 2\]"),
    ({"hardware": 99}, r"out of range \[0, 2\]"),
    ({"hardware": True}, "must be an integer"),
    ({"hardware": 1.0}, "must be an integer"),
    ({"hardware": None}, "must be an integer"),
    ({"hardware": "nope"}, "not a profile of this config"),
    ({"task": -1}, r"task -1 out of range \[0, 1\]"),
    ({"task": 2}, r"task 2 out of range \[0, 1\]"),
    ({"task": 1.5}, "must be an integer"),
    ({"task": "1"}, "must be an integer"),
])
def test_bad_hardware_or_task_index_is_a_clear_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NavEnv("smoke", **kwargs)


def test_numpy_integer_indices_are_accepted():
    env = NavEnv("smoke", task=np.int64(1), hardware=np.int32(2))
    assert env.profile.name == "new" and env.task == 1
    env.close()


def test_bad_reset_task_option_changes_nothing():
    env = NavEnv("smoke", task=0)
    env.reset(seed=3)
    before = _state(env)
    for task in (5, -1, 0.5, None):
        with pytest.raises(ValueError, match="options\\['task'\\]"):
            env.reset(seed=4, options={"task": task})
    assert env.task == 0
    for a, b in zip(before, _state(env)):
        np.testing.assert_array_equal(a, b)
    env.close()


def test_step_before_reset_raises_reset_needed():
    env = NavEnv("smoke")
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))
    env.close()
    vec = NavVectorEnv(num_envs=2, config="smoke")
    with pytest.raises(gym.error.ResetNeeded):
        vec.step(np.zeros((2, 2), np.float32))
    vec.close()
    wrapped = gym.make(ENV_ID, config="smoke")  # gymnasium's own order check agrees
    with pytest.raises(gym.error.ResetNeeded):
        wrapped.step(np.zeros(2, np.float32))
    wrapped.close()


@pytest.mark.parametrize("num_envs", [0, -1, 1.5, True, None])
def test_make_vec_with_no_envs_is_a_clear_value_error(num_envs):
    with pytest.raises(ValueError, match="num_envs must be an integer of at least 1"):
        gym.make_vec(ENV_ID, num_envs=num_envs, config="smoke")


@pytest.mark.parametrize("kwargs,message", [
    ({"tasks": [0, 5]}, r"tasks\[1\] 5 out of range \[0, 1\]"),
    ({"tasks": [-1, 0]}, r"tasks\[0\] -1 out of range"),
    ({"hardware": ["clean", -1]}, "hardware index -1 out of range"),
    ({"hardware": ["clean", "x"]}, "not a profile"),
    ({"tasks": [0]}, "must have num_envs = 2 entries"),
])
def test_vector_env_checks_its_tasks_and_hardware(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NavVectorEnv(num_envs=2, config="smoke", **kwargs)


def test_vector_env_refuses_a_nan_action_and_stays_clean():
    vec, fresh = NavVectorEnv(num_envs=2, config="smoke"), NavVectorEnv(num_envs=2, config="smoke")
    vec.reset(seed=5)
    with pytest.raises(ValueError, match="slot"):
        vec.step(np.array([[0.0, 0.0], [np.nan, 0.0]], np.float32))
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        vec.step(np.zeros((3, 2), np.float32))
    a = np.ones((2, 2), np.float32)
    np.testing.assert_array_equal(vec.reset(seed=9)[0], fresh.reset(seed=9)[0])
    np.testing.assert_array_equal(vec.step(a)[0], fresh.step(a)[0])
    vec.close()
    fresh.close()


@pytest.mark.parametrize("task_ids,slots,message", [
    ([0, 1, 9], None, r"task index out of range \[0, 3\]"),
    ([-1, 0, 0], None, "task index out of range"),
    ([0.5, 0, 0], None, "task_ids must be integers"),
    ([None, 0, 0], None, "task_ids must be integers"),
    ([0, 0], None, "do not match 3 slots"),
    (0, [3], r"slots must be a 1-D array of indices in \[0, 2\]"),
    (0, [-1], "slots must be"),
    (0, [0.0], "slots must be integers"),
])
def test_nav_batch_reset_checks_indices_before_changing_anything(batch_pair, task_ids, slots, message):
    batch = batch_pair[0]
    batch.reset([0, 1, 2], seed=1)
    before, rng_state = batch.observation(), batch.np_random.bit_generator.state
    with pytest.raises(ValueError, match=message):
        batch.reset(task_ids, slots, seed=2)
    np.testing.assert_array_equal(before, batch.observation())
    assert batch.np_random.bit_generator.state == rng_state

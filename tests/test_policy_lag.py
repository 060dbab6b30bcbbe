"""One iteration of policy lag (learner.policy_lag, learn/lagged.py): the rollout of iteration
k + 1 acts with the weights from before iteration k's update, gives the same numbers whether it
runs here or in the helper process, resumes from a checkpoint to the numbers of an uninterrupted
run, and leaves the hash of every on-policy config unchanged."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.core.processes import stop_helper
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.checkpoint import load_payload, save_checkpoint
from bullet_transfer.learn.ppo import Trainer


def _lagged(**more):
    return with_overrides(load_config("smoke"), {"learner.policy_lag": 1, **more})


def _digest(trainer: Trainer) -> str:
    return hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in trainer.model.parameters())).hexdigest()


def _train(cfg, iterations: int) -> tuple[str, list[dict]]:
    trainer = Trainer(cfg, 0, seed_everything(0))
    try:
        rows = [trainer.iterate() for _ in range(iterations)]
        return _digest(trainer), rows
    finally:
        trainer.close()


def _numbers(rows):
    return [{k: v for k, v in r.items() if "seconds" not in k} for r in rows]


def test_the_lagged_rollout_acts_with_the_weights_before_the_update():
    trainer = Trainer(_lagged(), 0, seed_everything(0))
    try:
        trainer.iterate()  # iteration 1 acted with theta_0 and launched iteration 2's rollout, also with theta_0
        before = trainer.lag._behaviour  # acted iteration 2's rollout (here: in this process)
        theta_0 = {k: v.clone() for k, v in before.state_dict().items()}
        theta_1 = trainer.model.state_dict()
        assert any(not torch.equal(theta_0[k], theta_1[k]) for k in theta_0)  # the update moved the policy
        res = trainer.lag.take(trainer.model)
        ro = res.rollout
        for weights, same in ((theta_0, True), (theta_1, False)):
            before.load_state_dict(weights)
            logp = before.action_dist(ro.obs, res.z.expand(ro.obs.shape[0], -1, -1)).log_prob(ro.actions).sum(-1)
            assert torch.allclose(logp, ro.logp, atol=1e-5) is same
    finally:
        trainer.close()


def test_the_helper_process_gives_the_numbers_of_a_rollout_here():
    here = _train(_lagged(), 5)
    eval_workers.set_eval_workers(1)
    try:
        aside = _train(_lagged(), 5)
    finally:
        eval_workers.set_eval_workers(0)
        stop_helper()
    assert aside[0] == here[0]
    assert _numbers(aside[1]) == _numbers(here[1])


def test_a_checkpoint_resumes_the_rollout_in_flight_to_the_uninterrupted_numbers(tmp_path):
    cfg = _lagged()
    whole, rows = _train(cfg, 6)
    first = Trainer(cfg, 0, seed_everything(0))
    try:
        for _ in range(3):
            first.iterate()
        save_checkpoint(tmp_path / "checkpoint.pt", first.model, first.state())
    finally:
        first.close()
    payload = load_payload(tmp_path / "checkpoint.pt")  # weights_only: the job in flight is plain tensors
    assert set(payload["lagged_rollout"]) == {"weights", "env_state", "torch_state"}
    resumed = Trainer(cfg, 0, seed_everything(123))  # another seed's streams: all must come from the file
    try:
        resumed.load_state(payload)
        later = [resumed.iterate() for _ in range(3)]
        assert _digest(resumed) == whole
        assert _numbers(later) == _numbers(rows[3:])
    finally:
        resumed.close()


def test_lag_changes_the_numbers_and_only_a_lagged_config_has_the_field_in_its_hash():
    smoke = load_config("smoke")
    assert with_overrides(smoke, {"learner.policy_lag": 0}).hash() == smoke.hash()
    assert "policy_lag" not in smoke.to_dict()["learner"]
    assert _lagged().hash() != smoke.hash() and _lagged().to_dict()["learner"]["policy_lag"] == 1
    assert _train(_lagged(), 3)[0] != _train(smoke, 3)[0]


def test_the_fine_tuning_grid_stays_on_policy():
    from bullet_transfer.adapt.finetune import finetune_trainer
    from bullet_transfer.learn.ppo import pretraining_model

    cfg = _lagged()
    trainer = finetune_trainer(cfg, 0, seed_everything(0), pretraining_model(cfg))
    try:
        assert trainer.lag is None
    finally:
        trainer.close()


@pytest.mark.parametrize("value", [2, -1, 0.5])
def test_a_lag_other_than_0_or_1_is_refused(value):
    with pytest.raises(ConfigError, match="policy_lag"):
        with_overrides(load_config("smoke"), {"learner.policy_lag": value})


def test_the_first_rollout_draws_from_its_own_stream_not_the_updates():
    trainer = Trainer(_lagged(), 0, seed_everything(0))
    try:
        global_before = torch.get_rng_state().clone()
        env_before = trainer.rng.bit_generator.state
        trainer.lag.launch(trainer.model)  # acted here, at once
        assert torch.equal(torch.get_rng_state(), global_before)
        assert trainer.rng.bit_generator.state == env_before  # advanced only when taken
        taken = trainer.lag.take(trainer.model)
        assert trainer.rng.bit_generator.state == taken.env_state != env_before
        assert not np.array_equal(taken.torch_state, global_before.numpy())
    finally:
        trainer.close()

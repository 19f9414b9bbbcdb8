"""PPO with the adaptive KL penalty (Schulman et al. 2017, eq. 8), as TF-Agents' PPOAgent runs it.

SB3's PPO only clips the importance ratio. The paper trained TF-Agents' PPOAgent with the ratio
unclipped (importance_ratio_clipping=0) and a KL penalty instead:

    loss = -mean(ratio * A) + vf_coef * mean((R - V)^2) - ent_coef * mean(entropy)
           + beta * KL + kl_cutoff_coef * max(0, KL - kl_cutoff_factor * kl_target)^2

with KL the batch mean of the analytic KL(old policy || new policy), and after each iteration
beta *= 1.5 when KL > kl_target * (1 + tol), beta /= 1.5 when KL < kl_target * (1 - tol).
Only `train()` changes: rollouts, GAE, normalization and saving are SB3's. A saved model loads as
a plain `PPO` (the policy is the same network).
"""

from __future__ import annotations

import copy
from typing import Any, cast

import numpy as np
import torch
from stable_baselines3 import PPO
from torch.distributions import Distribution, kl_divergence
from torch.nn import functional as F

__all__ = ["KLPenaltyPPO"]


class KLPenaltyPPO(PPO):
    def __init__(
        self,
        *args: Any,
        kl_target: float = 0.01,
        kl_beta: float = 1.0,
        kl_tolerance: float = 0.3,
        kl_cutoff_factor: float = 2.0,
        kl_cutoff_coef: float = 100.0,
        **kwargs: Any,
    ) -> None:
        kwargs["target_kl"] = None  # SB3's early stop: the penalty bounds the change instead
        super().__init__(*args, **kwargs)
        self.kl_target = kl_target
        self.kl_beta = kl_beta
        self.kl_tolerance = kl_tolerance
        self.kl_cutoff_factor = kl_cutoff_factor
        self.kl_cutoff_coef = kl_cutoff_coef

    def _minibatch_loss(self, data: Any, old_policy: Any) -> tuple[torch.Tensor, dict[str, float]]:
        obs, actions = data.observations, data.actions
        dist = self.policy.get_distribution(obs)
        log_prob = dist.log_prob(actions)
        values = self.policy.predict_values(obs).flatten()
        with torch.no_grad():
            old = old_policy.get_distribution(obs)
        kl = kl_divergence(_torch_dist(old), _torch_dist(dist))
        kl = (kl.sum(dim=-1) if kl.dim() > 1 else kl).mean()
        adv = data.advantages
        if self.normalize_advantage and len(adv) > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg_loss = -(torch.exp(log_prob - data.old_log_prob) * adv).mean()
        value_loss = F.mse_loss(data.returns, values)
        entropy = dist.entropy()
        entropy_loss = -(entropy.mean() if entropy is not None else -log_prob.mean())
        over = torch.clamp(kl - self.kl_cutoff_factor * self.kl_target, min=0.0)
        kl_loss = self.kl_beta * kl + self.kl_cutoff_coef * over**2
        loss = pg_loss + self.vf_coef * value_loss + self.ent_coef * entropy_loss + kl_loss
        parts = {
            "policy_gradient_loss": pg_loss.item(),
            "value_loss": value_loss.item(),
            "entropy_loss": entropy_loss.item(),
            "kl_penalty_loss": kl_loss.item(),
            "kl": kl.item(),
        }
        return loss, parts

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        old_policy = copy.deepcopy(self.policy)  # the policy that collected the rollout
        old_policy.set_training_mode(False)
        logs: dict[str, list[float]] = {}
        for _ in range(self.n_epochs):
            for data in self.rollout_buffer.get(self.batch_size):
                loss, parts = self._minibatch_loss(data, old_policy)
                self.policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                for key, value in {**parts, "loss": loss.item()}.items():
                    logs.setdefault(key, []).append(value)
        self._n_updates += self.n_epochs
        kl = self._batch_kl(old_policy)
        if kl > self.kl_target * (1 + self.kl_tolerance):
            self.kl_beta *= 1.5
        elif kl < self.kl_target * (1 - self.kl_tolerance):
            self.kl_beta = max(self.kl_beta / 1.5, 1e-16)
        for key, values in logs.items():
            self.logger.record(f"train/{key}", float(np.mean(values)))
        self.logger.record("train/approx_kl", kl)
        self.logger.record("train/kl_beta", self.kl_beta)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def _batch_kl(self, old_policy: Any) -> float:
        """The mean KL(old || new) over the whole rollout, after this iteration's epochs."""
        total, count = 0.0, 0
        with torch.no_grad():
            for data in self.rollout_buffer.get(None):
                old = old_policy.get_distribution(data.observations)
                new = self.policy.get_distribution(data.observations)
                kl = kl_divergence(_torch_dist(old), _torch_dist(new))
                kl = kl.sum(dim=-1) if kl.dim() > 1 else kl
                total += float(kl.sum())
                count += len(kl)
        return total / max(count, 1)


def _torch_dist(dist: Any) -> Distribution:
    # SB3's Gaussian (MuJoCo's continuous actions) wraps one torch Normal.
    return cast(Distribution, dist.distribution)

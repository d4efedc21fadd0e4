"""The LSTM β-VAE over trajectories of thesis Section 6.3 (needs ``advirl[detect]``).

Encoder: embeddings of ``(s_t, a_t)`` through a 2-layer LSTM; its last hidden state maps
to ``μ`` and ``log σ²`` of a diagonal Gaussian ``q(z | τ)``. Decoder: an ``LSTMCell``
that, from a latent sample ``z`` and the true states ``s_t``, predicts each action
``a_t``. The loss per trajectory is

    L(τ) = Σ_t −log p(a_t | z, s_0..s_t) + β · KL(q(z|τ) ‖ N(0, I)),   β = 0.1.

Two anomaly scores come out of it: the distance of ``μ(τ)`` from the median embedding
of the data (the expert cluster when most demonstrations are the expert's), and the
reconstruction error ``Σ_t −log p(a_t | μ(τ), s)``. Training is seeded and CPU-only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from advirl.data import Trajectories
from advirl.detection.settings import VAEConfig


class TrajectoryVAE(nn.Module):
    def __init__(self, n_states: int, n_actions: int, cfg: VAEConfig):
        super().__init__()
        if cfg.latent is None:
            raise ValueError("detect.vae.latent: unset; VAEConfig.for_world(name) fills it in")
        latent = cfg.latent
        self.state_embed = nn.Embedding(n_states, cfg.embed)
        self.action_embed = nn.Embedding(n_actions, cfg.embed)
        self.encoder = nn.LSTM(2 * cfg.embed, cfg.hidden, num_layers=2, batch_first=True)
        self.to_moments = nn.Linear(cfg.hidden, 2 * latent)
        self.init_state = nn.Linear(latent, 2 * cfg.hidden)
        self.decoder = nn.LSTMCell(latent + cfg.embed, cfg.hidden)
        self.to_logits = nn.Linear(cfg.hidden, n_actions)

    def encode(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.state_embed(states), self.action_embed(actions)], dim=-1)
        _, (h, _) = self.encoder(x)
        mu, log_var = self.to_moments(h[-1]).chunk(2, dim=-1)
        return mu, log_var

    def decode(self, z: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """Action logits ``(N, T, A)`` from latents ``(N, latent)`` and states ``(N, T)``."""
        h, c = torch.tanh(self.init_state(z)).chunk(2, dim=-1)
        embedded = self.state_embed(states)
        logits = []
        for t in range(states.shape[1]):
            h, c = self.decoder(torch.cat([z, embedded[:, t]], dim=-1), (h, c))
            logits.append(self.to_logits(h))
        return torch.stack(logits, dim=1)

    def losses(self, states: torch.Tensor, actions: torch.Tensor, beta: float, sample: bool = True):
        """Per-trajectory reconstruction and KL terms."""
        mu, log_var = self.encode(states, actions)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * log_var) if sample else mu
        logits = self.decode(z, states)
        recon = nn.functional.cross_entropy(logits.transpose(1, 2), actions, reduction="none").sum(dim=1)
        kl = -0.5 * torch.sum(1 + log_var - mu.pow(2) - log_var.exp(), dim=1)
        return recon, kl


@dataclass
class FittedVAE:
    model: TrajectoryVAE
    cfg: VAEConfig
    history: dict[str, list[float]]

    def _tensors(self, traj: Trajectories) -> tuple[torch.Tensor, torch.Tensor]:
        T = traj.horizon
        return torch.as_tensor(traj.states[:, :T]), torch.as_tensor(traj.actions)

    @torch.no_grad()
    def embed(self, traj: Trajectories) -> np.ndarray:
        """``μ(τ)`` for each trajectory, shape ``(N, latent)``."""
        return self.model.encode(*self._tensors(traj))[0].numpy()

    @torch.no_grad()
    def reconstruction_error(self, traj: Trajectories) -> np.ndarray:
        recon, _ = self.model.losses(*self._tensors(traj), self.cfg.beta, sample=False)
        return recon.numpy()

    def latent_distance(self, traj: Trajectories) -> np.ndarray:
        z = self.embed(traj)
        return np.linalg.norm(z - np.median(z, axis=0), axis=1)


def fit_vae(traj: Trajectories, n_states: int, n_actions: int, cfg: VAEConfig) -> FittedVAE:
    """Train the β-VAE on ``traj``; the history holds the mean total, reconstruction and KL per epoch."""
    if cfg.latent is None or cfg.epochs is None:
        raise ValueError("detect.vae: latent and epochs must be set; VAEConfig.for_world(name) fills them in")
    torch.manual_seed(cfg.seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        model = TrajectoryVAE(n_states, n_actions, cfg)
        optimiser = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        T = traj.horizon
        states, actions = torch.as_tensor(traj.states[:, :T]), torch.as_tensor(traj.actions)
        order = torch.Generator().manual_seed(cfg.seed)
        history: dict[str, list[float]] = {"total": [], "reconstruction": [], "kl": []}
        for _ in range(cfg.epochs):
            sums = np.zeros(3)
            for batch in torch.randperm(len(traj), generator=order).split(cfg.batch_size):
                recon, kl = model.losses(states[batch], actions[batch], cfg.beta)
                loss = (recon + cfg.beta * kl).mean()
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                sums += len(batch) * np.array([loss.item(), recon.mean().item(), kl.mean().item()])
            for key, value in zip(history, sums / len(traj), strict=True):
                history[key].append(float(value))
        model.eval()
        return FittedVAE(model, cfg, history)
    finally:
        torch.set_num_threads(threads)

"""Conditional VAE over actions, the policy of PGP and IGP (PGP slides 13-16).

The VAE is conditioned on the history encoding ``z_h`` of the backbone (``pgp.networks``):

    encoder  q(u | z_h, a) = N(mu, diag(exp(logvar)))          latent u of ``latent_dim`` (ref 16)
    decoder  p(a | z_h, u) = N(dec(z_h, u), sigma^2 I)         so -log p = 0.5 ||a - dec||^2 / sigma^2 + const
    prior    p(u) = N(0, I)

Per sample: ``recon = 0.5 ||a - dec(z_h, u)||^2 / sigma^2`` with ``u = mu + std * eps`` and
``kl = KL(q || p) = 0.5 sum(mu^2 + sigma^2 - 1 - log sigma^2)``.

* IGP (imitation): the plain ELBO over actions of success histories, ``mean(recon + beta * kl)``.
* PGP (Q-energy, slide 15-16): target pi(a | h) ~ exp(Q(h, a) / tau). Draw N uniform actions per history,
  weight them by self-normalised importance weights ``w = softmax(Q / tau)`` over the N (the proposal is
  uniform, so its density cancels), and minimise ``sum_n w_n (recon_n + beta * kl_n)`` per history,
  averaged over histories. With uniform weights (w = 1/N) this is exactly the plain ELBO on the N actions.

Sampling the policy is one decoder pass: u ~ N(0, I), a = dec(z_h, u). Defaults (ref): tau = 1, beta = 1.

Actions are normalised per dimension to the domain's action box (``norm``, a ``pgp.networks.ActionNorm``:
[-1, 1] per dimension) before the encoder and the reconstruction, and decoded actions are mapped back, so
``sigma`` is in box units and one setting serves every domain (issue 28). Without it a fixed sigma is in
the domain's own units: light-dark's 0.1 on [-2, 2] was fine, but on the fetching domains (x and y span
0.3 x 0.5 m, delta yaw +-pi) the reconstruction of x and y weighed next to nothing against the yaw's
and the KL, so the decoded placements collapsed to one point (x/y spread 1.1-1.3 cm against 23 cm for
uniform placements). ``NetConfig.vae_sigma`` is 0.05 in box units, which is light-dark's former 0.1
exactly (its box is [-2, 2]). A learned decoder variance was the other choice (it too would weigh each
dimension by its own scale); it was not taken because it adds weights the decoder's sampling never uses
(a proposal is the decoder's mean, a = dec(z_h, u)), a variance free to shrink makes the reconstruction
term unbounded and the training less stable, and a checkpoint without it could not be read unchanged;
the normalisation is a fixed map, no weight, and old checkpoints read it as the identity. With a unit-variance
decoder (sigma = 1) the KL term outweighs the reconstruction, the posterior collapses and every decoded
action is close to the weighted mean action: measured here, decoded actions then had a mean length of
0.24-0.37 against 1.0 for uniform actions, and the guided planners crawled (about 25 steps per success).
"""

from __future__ import annotations

import torch
from torch import nn


class ActionVAE(nn.Module):
    def __init__(self, cond_dim: int, act_dim: int, latent_dim: int = 16, hidden: int = 128, sigma: float = 0.1,
                 norm: nn.Module | None = None):
        """``norm``: the action box's normalisation (``ActionNorm``; None = identity). Actions in and out are
        in the domain's units; the encoder, the decoder and ``sigma`` work in the normalised units."""
        super().__init__()
        self.latent_dim = latent_dim
        self.inv_var = 1.0 / float(sigma) ** 2
        self.norm = norm
        self.enc = nn.Sequential(nn.Linear(cond_dim + act_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 2 * latent_dim))
        self.dec = nn.Sequential(nn.Linear(cond_dim + latent_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, act_dim))

    def loss_terms(self, cond: torch.Tensor, a: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-sample reconstruction and KL terms for conditions (..., c), actions (..., a), noise (..., latent);
        the reconstruction is measured in normalised units."""
        if self.norm is not None:
            a = self.norm(a)
        mu, logvar = self.enc(torch.cat([cond, a], dim=-1)).chunk(2, dim=-1)
        logvar = logvar.clamp(-10.0, 6.0)
        u = mu + torch.exp(0.5 * logvar) * eps  # reparameterisation
        a_hat = self.dec(torch.cat([cond, u], dim=-1))
        recon = 0.5 * self.inv_var * ((a - a_hat) ** 2).sum(-1)  # -log N(a; a_hat, sigma^2 I) up to a constant
        kl = 0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(-1)  # KL(q(u|h,a) || N(0, I))
        return recon, kl

    def decode(self, cond: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Actions in the domain's units: the decoder's output mapped back from the normalised box."""
        out = self.dec(torch.cat([cond, u], dim=-1))
        return out if self.norm is None else self.norm.inverse(out)


def elbo_loss(vae: ActionVAE, cond: torch.Tensor, a: torch.Tensor, eps: torch.Tensor, beta: float = 1.0) -> torch.Tensor:
    """Plain (negative) ELBO averaged over samples: mean(recon + beta * kl). IGP's policy loss."""
    recon, kl = vae.loss_terms(cond, a, eps)
    return (recon + beta * kl).mean()


def weighted_elbo_loss(vae: ActionVAE, cond: torch.Tensor, a: torch.Tensor, eps: torch.Tensor, weights: torch.Tensor,
                       beta: float = 1.0) -> torch.Tensor:
    """Q-weighted VAE loss of PGP: cond (B, N, c), actions (B, N, a), weights (B, N) summing to 1 over N.

    loss = mean_b sum_n w_bn (recon_bn + beta * kl_bn)      (slide 15: the Q-function-weighted loss)
    """
    recon, kl = vae.loss_terms(cond, a, eps)
    return (weights * (recon + beta * kl)).sum(-1).mean()


def q_weights(q: torch.Tensor, tau: float = 1.0) -> torch.Tensor:
    """Self-normalised importance weights of N uniform proposals for pi ~ exp(Q / tau): softmax over the last dim."""
    return torch.softmax(q / tau, dim=-1)

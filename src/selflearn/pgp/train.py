"""Training of the three learned guides from one ``HistoryBatch`` of search-tree histories (PGP slides 12-16).

* ``pgp``:    Preference-V and Preference-Q, one backbone, Bradley-Terry loss on pairs of all three rules
              (``pgp.preferences``), plus the Q-weighted VAE (N uniform actions per success history,
              weights softmax(Q / tau), the backbone encoding detached so the VAE does not move its own
              target Q).
* ``sf-pgp``: the same with success-vs-failure pairs only (rule 1).
* ``igp``:    imitation-guided (AlphaGo style): V = sigmoid(head) regressed by MSE on the 0/1 outcome of
              the executed episodes (every node of an executed episode gets its episode's outcome), and
              the VAE trained by the plain ELBO on the actions of success histories. Same structure as
              PGP: the VAE reads a *detached* backbone encoding, so the backbone is trained by the value
              loss alone (the reference trains its imitation policy and its MSE value as separate
              networks, so neither loss shapes the other's encoder), and the weights kept are those of
              the lowest held-out *value* loss.

One gradient step of PGP, top to bottom (``_pgp_step``):
    pairs (h_i, h_j, y) ~ MixedPairSampler                              y = P(h_i preferred to h_j)
    z = backbone(goal, history)                                         causal: z_t for every prefix
    L_V = CE(softmax(V(h_i), V(h_j)), (y, 1 - y))  over non-terminal pairs   Bradley-Terry on V (slide 12)
    L_Q = CE(softmax(Q(h_i-1, a_i), Q(h_j-1, a_j)), (y, 1 - y))  every pair  and on Q of the action into the node
    a_1..a_N ~ U(A);  w = softmax(Q(h, a_n) / tau)                      self-normalised weights (slide 15-16)
    L_pi = sum_n w_n [0.5 ||a_n - dec(h, u_n)||^2 + beta KL(q(u|h,a_n) || N(0,I))]
    minimise L_V + L_Q + L_pi with AdamW

Non-terminal pairs (issue 28, ``TrainConfig.value_pairs``): V learns only from pairs where neither node is
the last of its history (``preferences.nonterminal_mask``), the nodes the search asks V about; half of
each batch (``nonterminal_share``) is drawn from such pairs, the other half from all pairs, on all of which
Q learns (Q(h, a) of the action that reaches the goal is what the policy's weights need). Measured on 20
fetch-known episodes before this, 67 % of the held-out success-vs-failure pairs held a terminal success
node, which V separated at the first evaluation while its accuracy on the rest never rose.
Actions enter the network normalised to the domain's action box (``NetConfig.act_low`` / ``act_high``
from the dataset's meta, ``action_box_of``; ``pgp.vae``).

The preference scores are unbounded logits with an arbitrary offset (Bradley-Terry is shift invariant),
while POMCPOW adds values to rewards. After training, ``V`` is therefore mapped to a success
probability by a monotone two-parameter logistic fit (Platt scaling, ``a > 0``) on the executed
episodes' non-terminal nodes (all of them with value_pairs "all"), the same targets IGP regresses on; the guide values a node by ``value_scale * p``
(default 100, the goal reward). The ranking the preferences learned is kept unchanged.

Early stopping (ref): every ``eval_every`` steps a selection score on held-out data (whole planning
episodes held out) is measured; the best weights are kept and training stops after ``patience``
evaluations without improvement, or at the ``steps`` cap (recorded in the checkpoint with the best
step). The score: PGP and SF-PGP, the preference accuracy of V on held-out PGP pairs without a terminal
node (``acc_nt``; SF-PGP on its success-vs-failure pairs among them, ``acc_sf_nt``; the all-pairs
accuracy where the held-out episodes have no such pair, and with value_pairs "all" as before issue 28;
``selection_keys``); IGP, its held-out value loss (the MSE it minimises).
The method's own held-out loss and the held-out accuracy (all strict pairs, rule-1 pairs, rule-3 pairs,
and the same over non-terminal pairs, ``*_nt``) are recorded for every method, IGP included, as the
common yard stick of the training curves.

Policy phase (``fit_policy``, every method): the selection score can peak long before the VAE has
learned its proposals (on the fetching domains PGP's best step was the first evaluation, and PGP then
proposed placements of which nearly all were infeasible). Since the VAE reads a detached encoding, it
is then trained alone on the frozen selected backbone and heads (same loss; V and Q do not change) until
its own held-out loss stops improving, and its best weights are kept.

Domains whose policy proposes only some actions (``policy_proposes`` / ``sample_policy_actions`` of the
model; the fetching domains: PLACE, as the reference, while PICK stays the random guide's) restrict the
VAE to the decision points whose action is of that kind, with uniform candidates of that kind.

CPU defaults (``TrainConfig()``) versus the reference (``TrainConfig.reference()``, PGP slides 12-16):
width 64 / 1 layer / feed-forward 256 instead of 128 / 3 / 512 (inside the search every new node costs
one token through every layer, and on a CPU core a layer costs about 45 us per node, so one layer
keeps a guided simulation within a few times an unguided one); 128 pairs per step instead of batch
4096; lr 1e-3 instead of 1e-4 (fewer steps); at most 10000 steps, patience 5 evaluations every 100
steps (with caps of 1000 and then 2000 PGP's best step was at or next to the cap, so early stopping never
fired; at 10000 every light-dark model stops early, PGP after 2800-2900 steps: the cap is a safety
bound, and the checkpoint records the cap, the steps run and whether early stopping ended the run);
32 histories x 32 actions for the VAE instead of 64 x 64. Both presets use a VAE decoder standard
deviation of 0.05 in normalised action units (``NetConfig.vae_sigma``, light-dark's former 0.1 in its
own units; see ``pgp.vae`` for why not 1) and clip the gradients of the history network and of the VAE
apart.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from selflearn.core.errors import NonFiniteError, UserError
from selflearn.core.figures import new_figure, save_figure
from selflearn.core.fileio import atomic_write_text
from selflearn.core.limits import check_number
from selflearn.pgp.checkpoint import METHODS, Checkpoint, discard, save_checkpoint
from selflearn.pgp.networks import GuideModel, NetConfig, bradley_terry_loss
from selflearn.pgp.preferences import NodePool, Pairs, PairSampler, nonterminal_mask
from selflearn.pgp.vae import elbo_loss, q_weights, weighted_elbo_loss
from selflearn.plan.history import HistoryBatch
from selflearn.core.progress import progress as progress_bar

ActionSampler = Callable[[int, np.random.Generator], np.ndarray]

#: gradients of the history network and of the VAE are clipped apart to this norm, so the VAE's larger
#: loss scale cannot shrink V's and Q's steps
GRAD_CLIP_NORM = 1.0
#: a held-out loss counts as better than the best so far only when lower by more than this
MIN_IMPROVEMENT = 1e-4
#: the fixed held-out draws come from seed + offset, apart from the training stream (seed itself):
#: the held-out PGP pairs of the accuracy curve, the held-out batch of the early-stopping loss, and the
#: VAE noise of that loss
EVAL_PAIRS_SEED, HELDOUT_BATCH_SEED, HELDOUT_NOISE_SEED = 1, 2, 3
#: the held-out batch of the early-stopping loss is this many training batches
HELDOUT_BATCHES = 4
#: nodes encoded per network call outside training (accuracy, calibration)
ENCODE_CHUNK = 512
#: calibration: at most this many executed-episode nodes, L2 penalty on log a, L-BFGS iterations
CALIBRATION_MAX_NODES, CALIBRATION_L2, CALIBRATION_ITERS = 20_000, 1e-4, 200
IDENTITY_CALIBRATION = {"a": 1.0, "b": 0.0}
#: the pairs Preference-V may learn from (``TrainConfig.value_pairs``)
VALUE_PAIRS = ("nonterminal", "all")
#: the held-out non-terminal pairs of the accuracy curve come from seed + this (see EVAL_PAIRS_SEED)
EVAL_NONTERMINAL_SEED = 4
#: the TrainConfig fields that are flags of 'selflearn pgp train' and 'pgp run', named so in messages
FLAGS = {"steps": "--steps", "lr": "--lr"}


def _setting(name: str) -> str:
    """How a message names a TrainConfig field: its flag where it has one, else the training setting."""
    return FLAGS.get(name, f"training setting {name}")


@dataclass(frozen=True)
class TrainConfig:
    method: str = "pgp"
    steps: int = 10000  # the cap; early stopping (patience evaluations without gain) ends training before it
    batch_pairs: int = 128  # preference pairs per step (PGP, SF-PGP)
    value_batch: int = 128  # executed-episode nodes per step (IGP value)
    policy_batch: int = 128  # success nodes per step (IGP imitation)
    vae_histories: int = 32  # histories per step for the Q-weighted VAE (ref 64)
    vae_actions: int = 32  # uniform actions per history (ref 64)
    tau: float = 1.0
    beta: float = 1.0
    lr: float = 1e-3
    weight_decay: float = 1e-2
    success_pair_prob: float = 0.5
    heldout_fraction: float = 0.1
    heldout_pairs: int = 1024
    eval_every: int = 100
    patience: int = 5
    #: after the backbone and heads are selected, train the VAE alone on the frozen selected backbone until
    #: its own held-out loss stops improving (at most ``steps`` more). Off by default; the pipeline takes
    #: the domain's choice (``policy_phase`` in its registration: on for the fetching domains, whose
    #: selected step comes before the VAE has learned; off on light-dark, where it measured worse)
    policy_phase: bool = False
    #: the pairs Preference-V learns from and is selected on (issue 28): "nonterminal", the pairs where
    #: neither node is the last of its history (the only nodes the search asks V about), or "all", every
    #: strict pair as before issue 28 (then 67 % of the fetching domains' pairs hold a terminal success
    #: node, which V separates at once and the search never asks about). Q always learns from every pair:
    #: Q(h, a) of the action that enters the goal is what the policy's weights need most.
    value_pairs: str = "nonterminal"
    #: with value_pairs "nonterminal": the share of each batch of pairs (training and the held-out loss)
    #: drawn from non-terminal pairs; the rest is drawn from all pairs, of which V uses the non-terminal ones
    nonterminal_share: float = 0.5
    seed: int = 0
    net: dict[str, Any] = field(default_factory=dict)  # NetConfig overrides

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UserError(f"unknown method {self.method!r}; choose one of: {', '.join(METHODS)}")
        if self.value_pairs not in VALUE_PAIRS:
            raise UserError(f"training setting value_pairs must be one of {', '.join(VALUE_PAIRS)}, "
                            f"got {self.value_pairs!r}")
        for name in ("steps", "batch_pairs", "value_batch", "policy_batch", "vae_histories", "vae_actions", "eval_every"):
            if getattr(self, name) < 1:
                raise UserError(f"{_setting(name)} must be >= 1, got {getattr(self, name)}")
        # every float finite and in its range, NaN and infinities refused by name (--lr inf would train
        # until the loss became NaN)
        for name, low, high, low_open, high_open in (("lr", 0, None, True, False), ("tau", 0, None, True, False),
                                                     ("beta", 0, None, False, False),
                                                     ("weight_decay", 0, None, False, False),
                                                     ("success_pair_prob", 0, 1, False, False),
                                                     ("nonterminal_share", 0, 1, False, False),
                                                     ("heldout_fraction", 0, 1, False, True)):
            check_number(getattr(self, name), _setting(name), low=low, high=high, low_open=low_open,
                         high_open=high_open)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def reference(cls, method: str = "pgp", **overrides: Any) -> "TrainConfig":
        """The reference code's light-dark settings (PGP slides 12-16): width 128, 3 layers, ff 512, lr 1e-4,
        batch 4096 (2048 pairs), 64 x 64 VAE samples, early stopping."""
        net = dict(d_model=128, n_layers=3, n_heads=1, d_ff=512, dropout=0.1, head_hidden=128, vae_hidden=256)
        base = cls(method=method, steps=20000, batch_pairs=2048, value_batch=2048, policy_batch=2048, vae_histories=64,
                   vae_actions=64, lr=1e-4, eval_every=250, patience=8, net=net)
        return replace(base, **overrides)


def observation_image_of(meta: dict[str, Any], obs_dim: int) -> tuple:
    """(channels, height, width) of the image in the dataset's observations, () when they are vectors:
    the ``obs_image`` the collection recorded, else what the dataset's domain declares (its model's
    ``observation_image``), when that fits ``obs_dim``."""
    if "obs_image" in meta:
        return tuple(meta["obs_image"] or ())
    name = meta.get("domain")
    if not isinstance(name, str):
        return ()
    from selflearn.plan.registry import DOMAINS

    DOMAINS.discover("selflearn.envs")
    try:
        model, _ = DOMAINS.get(name).obj().sample_problem(np.random.default_rng(0))
    except (UserError, ImportError):  # a domain not known here: treat its observations as vectors
        return ()
    image = tuple(getattr(model, "observation_image", ()) or ())
    return image if image and int(np.prod(image)) <= obs_dim else ()


def action_box_of(meta: dict[str, Any], act_dim: int) -> tuple[tuple, tuple]:
    """(low, high) of the domain's action box as the collection recorded it (meta ``action_low`` /
    ``action_high``), the box the network normalises actions to; ((), ()) (identity) when the dataset
    records none, or none that fits (``act_dim`` finite numbers each, low <= high)."""
    low, high = meta.get("action_low"), meta.get("action_high")
    try:
        lo, hi = np.asarray(low, float).reshape(-1), np.asarray(high, float).reshape(-1)
    except (TypeError, ValueError):
        return (), ()
    if lo.shape != (act_dim,) or hi.shape != (act_dim,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()) \
            or np.any(lo > hi):
        return (), ()
    return tuple(lo.tolist()), tuple(hi.tolist())


def net_config_for(ds: HistoryBatch, overrides: dict[str, Any]) -> NetConfig:
    horizon = int(ds.meta.get("horizon", ds.max_length))
    max_len = max(horizon, ds.max_length) + 2  # goal + o_0 + steps
    image = observation_image_of(ds.meta, ds.obs_dim)  # image observations get the CNN token encoder
    low, high = action_box_of(ds.meta, ds.action_dim)  # actions normalised to the domain's box (issue 28)
    return NetConfig(**{**dict(obs_dim=ds.obs_dim, act_dim=ds.action_dim, goal_dim=ds.goal_dim, max_len=max_len,
                               obs_image=image, act_low=low, act_high=high), **overrides})


# ---- batches ----------------------------------------------------------------------------------------
def _encode_nodes(model: GuideModel, ds: HistoryBatch, hist: np.ndarray, t: np.ndarray):
    """z_t (node), z_{t-1} (its parent, where a_t was chosen) and a_t for nodes (hist, t), t >= 1."""
    T = int(t.max())
    if model.net.obs_enc is not None:  # images: each distinct one through the CNN once (most repeat in a batch)
        g, a, o, index = ds.gather_distinct(hist, T)
        z = model.net.encode(torch.from_numpy(g), torch.from_numpy(a), torch.from_numpy(o), torch.from_numpy(index))
    else:
        g, a, o = ds.gather(hist, T)
        z = model.net.encode(torch.from_numpy(g), torch.from_numpy(a), torch.from_numpy(o))  # (B, T+2, d)
    idx = torch.arange(len(hist))
    tt = torch.from_numpy(t)
    return z[idx, tt + 1], z[idx, tt], torch.from_numpy(a)[idx, tt]


def pair_scores(model: GuideModel, ds: HistoryBatch, pairs: Pairs):
    """(V_i, V_j, Q_i, Q_j, z_parent, success, a_t) for a batch of pairs, one backbone pass."""
    hist = np.concatenate([pairs.hist_i, pairs.hist_j])
    t = np.concatenate([pairs.t_i, pairs.t_j])
    z_t, z_prev, a_t = _encode_nodes(model, ds, hist, t)
    v = model.net.value(z_t)
    q = model.net.q_value(z_prev, a_t)
    n = len(pairs)
    return v[:n], v[n:], q[:n], q[n:], z_prev, ds.success[hist], a_t


def _pgp_vae_loss(model: GuideModel, cond: torch.Tensor, cfg: TrainConfig, action_sampler: ActionSampler,
                  rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
    K, N = cond.shape[0], cfg.vae_actions
    actions = torch.from_numpy(np.asarray(action_sampler(K * N, rng), np.float32).reshape(K, N, -1))
    cond_e = cond.detach()[:, None, :].expand(K, N, cond.shape[-1])
    with torch.no_grad():
        w = q_weights(model.net.q_value(cond_e, actions), cfg.tau)  # w_n = softmax(Q(h, a_n) / tau)
    eps = torch.randn(K, N, model.vae.latent_dim, generator=gen)
    return weighted_elbo_loss(model.vae, cond_e, actions, eps, w, cfg.beta)


class MixedPairSampler:
    """Pairs of which a share ``share`` is drawn from a non-terminal ``PairSampler`` and the rest from one
    over all nodes (``TrainConfig.nonterminal_share``); without a non-terminal sampler, all pairs."""

    def __init__(self, every: PairSampler, nonterminal: PairSampler | None, share: float):
        self.every, self.nonterminal, self.share = every, nonterminal, float(share)

    def sample(self, n: int) -> Pairs:
        if self.nonterminal is None or self.share <= 0:
            return self.every.sample(n)
        k = int(round(self.share * n))
        if k >= n:
            return self.nonterminal.sample(n)
        return Pairs.concat([self.nonterminal.sample(k), self.every.sample(n - k)])


def _pgp_step(model, ds, sampler, cfg: TrainConfig, action_sampler, rng, gen, pairs: Pairs | None = None,
              policy_filter=None):
    pairs = pairs if pairs is not None else sampler.sample(cfg.batch_pairs)
    y = torch.from_numpy(pairs.y)
    v_i, v_j, q_i, q_j, z_prev, success, a_t = pair_scores(model, ds, pairs)
    if cfg.value_pairs == "nonterminal":  # V only where the search asks it: pairs without a terminal node
        keep = torch.from_numpy(nonterminal_mask(ds, pairs))
        loss_v = bradley_terry_loss(v_i[keep], v_j[keep], y[keep]) if bool(keep.any()) else v_i.sum() * 0.0
    else:
        loss_v = bradley_terry_loss(v_i, v_j, y)  # P(h_i > h_j) = softmax(V(h_i), V(h_j))
    loss_q = bradley_terry_loss(q_i, q_j, y)  # the same preference on Q(h_{t-1}, a_t), every pair
    sel = np.flatnonzero(success)  # decision points on success histories ...
    if policy_filter is not None:  # ... where the action taken is of the kind the policy proposes (fetch: PLACE)
        sel = sel[np.asarray(policy_filter(a_t[torch.from_numpy(sel)].numpy()), dtype=bool)]
    sel = sel[: cfg.vae_histories]
    if len(sel):
        loss_pi = _pgp_vae_loss(model, z_prev[torch.from_numpy(sel)], cfg, action_sampler, rng, gen)
    else:  # no such decision point in this batch: the VAE sits this step out
        loss_pi = z_prev.sum() * 0.0
    return loss_v + loss_q + loss_pi, dict(loss_v=loss_v.item(), loss_q=loss_q.item(), loss_pi=loss_pi.item())


class _IGPSampler:
    """Nodes of executed episodes (value targets = episode outcome) and of success histories (imitation)."""

    def __init__(self, ds: HistoryBatch, hist_ids: np.ndarray, rng: np.random.Generator, policy_filter=None):
        ids = np.asarray(hist_ids, dtype=np.int64)
        self.value_pool = NodePool(ds, ids[ds.executed[ids]])
        # imitation at the decision points of the kind the policy proposes (fetch: PLACE; light-dark: all)
        self.policy_pool = NodePool(ds, ids[ds.success[ids]], policy_filter)
        self.ds, self.rng = ds, rng
        if len(self.value_pool) == 0:
            raise UserError("the dataset has no executed episode to regress IGP's value on")
        if len(self.policy_pool) == 0:
            raise UserError("the dataset has no success history for IGP to imitate; collect more planning episodes")

    def sample(self, nv: int, npi: int):
        vh, vt = self.value_pool.sample(nv, self.rng)
        ph, pt = self.policy_pool.sample(npi, self.rng)
        return vh, vt, ph, pt


def _igp_step(model, ds, sampler: _IGPSampler, cfg: TrainConfig, gen, batch=None):
    vh, vt, ph, pt = batch if batch is not None else sampler.sample(cfg.value_batch, cfg.policy_batch)
    z_t, z_prev, a_t = _encode_nodes(model, ds, np.concatenate([vh, ph]), np.concatenate([vt, pt]))
    n = len(vh)
    target = torch.from_numpy(ds.success[vh].astype(np.float32))
    loss_v = F.mse_loss(torch.sigmoid(model.net.value(z_t[:n])), target)  # (V(h) - 1[success])^2
    eps = torch.randn(len(ph), model.vae.latent_dim, generator=gen)
    # imitate a_t on success histories; the encoding is detached (as PGP's VAE), so only V trains the backbone
    loss_pi = elbo_loss(model.vae, z_prev[n:].detach(), a_t[n:], eps, cfg.beta)
    return loss_v + loss_pi, dict(loss_v=loss_v.item(), loss_pi=loss_pi.item())


# ---- evaluation -------------------------------------------------------------------------------------
@torch.no_grad()
def pair_accuracy(model: GuideModel, ds: HistoryBatch, pairs: Pairs, chunk: int = ENCODE_CHUNK,
                  nonterminal: Pairs | None = None) -> dict[str, float]:
    """Accuracy of V on strict pairs: all, success-vs-failure (rule 1), success-vs-success (rule 3); with
    ``nonterminal`` (pairs without a terminal node), the same on those as ``acc_nt``, ``acc_sf_nt``,
    ``acc_steps_nt``."""
    out = _pair_accuracy(model, ds, pairs, chunk)
    if nonterminal is not None:
        out.update({k + "_nt": v for k, v in _pair_accuracy(model, ds, nonterminal, chunk).items()})
    return out


def _pair_accuracy(model: GuideModel, ds: HistoryBatch, pairs: Pairs, chunk: int = ENCODE_CHUNK) -> dict[str, float]:
    if len(pairs) == 0:
        return {"acc": float("nan"), "acc_sf": float("nan"), "acc_steps": float("nan")}
    was = model.training
    model.eval()
    vi, vj = [], []
    for s in range(0, len(pairs), chunk):
        part = Pairs(*(x[s:s + chunk] for x in (pairs.hist_i, pairs.t_i, pairs.hist_j, pairs.t_j, pairs.y)))
        a, b, *_ = pair_scores(model, ds, part)
        vi.append(a)
        vj.append(b)
    model.train(was)
    v_i, v_j = torch.cat(vi).numpy(), torch.cat(vj).numpy()
    y = pairs.y
    both = ds.success[pairs.hist_i] & ds.success[pairs.hist_j]
    right = (v_i > v_j) == (y > 0.5)
    out = {}
    for name, mask in (("acc", y != 0.5), ("acc_sf", (y != 0.5) & ~both), ("acc_steps", (y != 0.5) & both)):
        out[name] = float(right[mask].mean()) if mask.any() else float("nan")
    return out


@torch.no_grad()
def calibrate(model: GuideModel, ds: HistoryBatch, rows: np.ndarray, method: str,
              max_nodes: int = CALIBRATION_MAX_NODES, seed: int = 0, nonterminal: bool = False) -> dict[str, float]:
    """Monotone map p = sigmoid(a V + b), a > 0, fitted on executed-episode nodes (identity for IGP): the
    non-terminal ones (``nonterminal``, issue 28), the nodes the search asks V about, else all."""
    if method == "igp":
        return dict(IDENTITY_CALIBRATION)
    ids = np.asarray(rows, dtype=np.int64)
    h, t = ds.nodes(ids[ds.executed[ids]])
    if nonterminal:
        keep = t < ds.lengths[h]
        h, t = h[keep], t[keep]
    if len(h) > max_nodes:
        pick = np.random.default_rng(seed).choice(len(h), max_nodes, replace=False)
        h, t = h[pick], t[pick]
    y = ds.success[h].astype(np.float64)
    if len(h) == 0 or y.min() == y.max():  # nothing to fit: keep the ranking, centred
        return dict(IDENTITY_CALIBRATION)
    model.eval()
    v = torch.cat([model.net.value(_encode_nodes(model, ds, h[s:s + ENCODE_CHUNK], t[s:s + ENCODE_CHUNK])[0])
                   for s in range(0, len(h), ENCODE_CHUNK)]).double()
    log_a = torch.zeros((), dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    yt = torch.from_numpy(y)
    opt = torch.optim.LBFGS([log_a, b], max_iter=CALIBRATION_ITERS, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        with torch.enable_grad():
            loss = F.binary_cross_entropy_with_logits(log_a.exp() * v + b, yt) + CALIBRATION_L2 * log_a**2
            loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    a_val, b_val = float(log_a.exp()), float(b)
    if not (math.isfinite(a_val) and math.isfinite(b_val)):
        return dict(IDENTITY_CALIBRATION)
    return {"a": a_val, "b": b_val}


# ---- the loop ---------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    checkpoint: Checkpoint
    curve: list[dict[str, float]]
    seconds: float
    best_step: int
    heldout: dict[str, float]
    steps_run: int = 0  # gradient steps actually taken (<= the cap ``TrainConfig.steps``)
    stopped_early: bool = False  # True when early stopping ended training before the cap
    policy: dict[str, Any] = field(default_factory=dict)  # the policy phase: best step, steps run, early stop


@dataclass
class _Split:
    """Rows to train on and to hold out (whole planning episodes); ``heldout_is_train`` when too little
    data was there to hold any out (then the held-out figures are measured on training data)."""

    train: np.ndarray
    heldout: np.ndarray
    heldout_is_train: bool


def split_rows(ds: HistoryBatch, cfg: TrainConfig) -> _Split:
    train_ids, held_ids = ds.episode_split(cfg.heldout_fraction, cfg.seed)
    if not ds.success[train_ids].any():  # the held-out episodes hold every success: train on everything
        train_ids = np.arange(len(ds))
    if len(held_ids) == 0 or not ds.success[held_ids].any():
        return _Split(train_ids, train_ids, True)
    return _Split(train_ids, held_ids, False)


@dataclass
class _Objective:
    """One method's loss: ``step(batch=None, gen, rng) -> (loss, parts)`` on a fresh training batch or on a
    given one, and the fixed held-out batch early stopping measures."""

    step: Callable[..., tuple[torch.Tensor, dict[str, float]]]
    heldout_batch: Any
    #: the held-out score that selects the weights (lower is better): PGP / SF-PGP minus the held-out
    #: preference accuracy over non-terminal pairs (``selection_key``), IGP its held-out value loss; from
    #: (held-out loss parts, accuracy dict)
    selection: Callable[[dict[str, float], dict[str, float]], float] = lambda parts, acc: -acc["acc"]


def make_objective(model: GuideModel, ds: HistoryBatch, cfg: TrainConfig, split: _Split,
                   action_sampler: ActionSampler, rng: np.random.Generator, gen: torch.Generator,
                   policy_filter=None) -> _Objective:
    """PGP / SF-PGP: Bradley-Terry on their pair rule plus the Q-weighted VAE; IGP: regression + ELBO.
    ``policy_filter(actions) -> mask``: the VAE learns only at decision points whose action passes it (the
    kind the domain's policy proposes; None: every decision point)."""
    held_rng = np.random.default_rng(cfg.seed + HELDOUT_BATCH_SEED)
    if cfg.method in ("pgp", "sf-pgp"):
        sampler = _pair_sampler(ds, split.train, cfg, rng)
        held = _pair_sampler(ds, split.heldout, cfg, held_rng).sample(
            min(cfg.heldout_pairs, HELDOUT_BATCHES * cfg.batch_pairs))

        def step(batch=None, g=gen, r=rng):
            return _pgp_step(model, ds, sampler, cfg, action_sampler, r, g, batch, policy_filter)

        keys = selection_keys(cfg)
        return _Objective(step, held, selection=lambda parts, acc: -_first_finite(acc, keys))
    sampler = _IGPSampler(ds, split.train, rng, policy_filter)
    held = _IGPSampler(ds, split.heldout, held_rng, policy_filter).sample(HELDOUT_BATCHES * cfg.value_batch,
                                                          HELDOUT_BATCHES * cfg.policy_batch)

    def igp_step(batch=None, g=gen, r=rng):
        return _igp_step(model, ds, sampler, cfg, g, batch)

    return _Objective(igp_step, held, selection=lambda parts, acc: parts["loss_v"])


def _pair_sampler(ds: HistoryBatch, rows: np.ndarray, cfg: TrainConfig, rng: np.random.Generator):
    """The method's pairs over ``rows``: with value_pairs "nonterminal" a ``MixedPairSampler`` (a share
    of the pairs without a terminal node), else a plain ``PairSampler`` (as before issue 28)."""
    every = PairSampler(ds, rows, cfg.method, cfg.success_pair_prob, rng)
    if cfg.value_pairs != "nonterminal":
        return every
    try:
        nonterminal = PairSampler(ds, rows, cfg.method, cfg.success_pair_prob, rng, nonterminal=True)
    except UserError:  # no non-terminal success node (or failure node, SF-PGP) there: all pairs
        nonterminal = None
    return MixedPairSampler(every, nonterminal, cfg.nonterminal_share)


def selection_keys(cfg: TrainConfig) -> tuple[str, ...]:
    """The held-out accuracies that select PGP's and SF-PGP's weights, the first finite one counting:
    PGP the non-terminal strict pairs (``acc_nt``), SF-PGP their success-vs-failure ones (the pairs it
    learns); then the same over all pairs where the held-out episodes hold no non-terminal pair. With
    value_pairs "all", the all-pairs accuracy as before issue 28."""
    own = ("acc",) if cfg.method == "pgp" else ("acc_sf", "acc")
    if cfg.value_pairs != "nonterminal":
        return own
    return tuple(k + "_nt" for k in own) + own


def _first_finite(acc: dict[str, float], keys: tuple[str, ...]) -> float:
    for k in keys:
        v = acc.get(k, float("nan"))
        if isinstance(v, (int, float)) and math.isfinite(v):
            return float(v)
    return float("nan")


def heldout_loss(model: GuideModel, objective: _Objective, cfg: TrainConfig) -> tuple[float, dict[str, float]]:
    """The objective on its fixed held-out batch, in eval mode, with fixed VAE noise: (loss, its parts)."""
    model.eval()
    with torch.no_grad():
        loss, parts = objective.step(objective.heldout_batch, torch.Generator().manual_seed(cfg.seed + HELDOUT_NOISE_SEED),
                                     np.random.default_rng(cfg.seed + HELDOUT_NOISE_SEED))
    model.train()
    return float(loss), parts


class _Best:
    """The best weights so far by held-out selection score (lower is better), and the patience count."""

    def __init__(self, model: torch.nn.Module, patience: int):
        self.loss, self.step, self.bad = math.inf, 0, 0
        self.patience = patience
        self.last_step, self.stopped_early = 0, False  # the last step run; True when patience ran out
        self.state = {k: v.clone() for k, v in model.state_dict().items()}

    def update(self, model: torch.nn.Module, loss: float, step: int) -> bool:
        """Record an evaluation; True when training should stop (patience exhausted)."""
        self.last_step = step
        if loss < self.loss - MIN_IMPROVEMENT:
            self.loss, self.step, self.bad = loss, step, 0
            self.state = {k: v.clone() for k, v in model.state_dict().items()}
            return False
        self.bad += 1
        self.stopped_early = self.bad >= self.patience
        return self.stopped_early


def _gradient_step(model: GuideModel, opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.net.parameters(), GRAD_CLIP_NORM)  # clipped apart (GRAD_CLIP_NORM)
    torch.nn.utils.clip_grad_norm_(model.vae.parameters(), GRAD_CLIP_NORM)
    opt.step()


def fit(model: GuideModel, ds: HistoryBatch, cfg: TrainConfig, objective: _Objective, eval_pairs: Pairs,
        show_progress: bool, on_non_finite: Callable[[_Best, list], None],
        eval_nonterminal: Pairs | None = None) -> tuple[_Best, list[dict[str, float]]]:
    """The gradient steps with periodic held-out evaluation and early stopping; returns the best weights
    and the curve. A non-finite loss calls ``on_non_finite(best, curve)`` (which saves) and raises.
    ``eval_nonterminal``: the held-out non-terminal pairs of ``acc_nt`` (the selection's accuracy)."""
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    best, curve, running, start = _Best(model, cfg.patience), [], [], time.perf_counter()
    model.train()
    with progress_bar(f"train {cfg.method}", total=cfg.steps, enabled=show_progress) as bar:
        for step in range(1, cfg.steps + 1):
            loss, parts = objective.step()
            if not torch.isfinite(loss):
                on_non_finite(best, curve)
                raise NonFiniteError(f"{cfg.method} training loss became {float(loss)} at step {step}; "
                                     f"kept the best weights (step {best.step}); lower --lr")
            _gradient_step(model, opt, loss)
            running.append(loss.item())
            bar.advance(1)
            if step % cfg.eval_every and step != cfg.steps:
                continue
            held, held_parts = heldout_loss(model, objective, cfg)
            acc = pair_accuracy(model, ds, eval_pairs, nonterminal=eval_nonterminal)
            score = objective.selection(held_parts, acc)
            curve.append(dict(step=step, train_loss=float(np.mean(running)), heldout_loss=held, selection=score,
                              **acc, **parts, seconds=time.perf_counter() - start))
            running = []
            bar.update(info=f"held-out loss {held:.3f} acc {acc['acc']:.3f} non-terminal {acc.get('acc_nt', float('nan')):.3f}")
            if best.update(model, score, step):
                break
    return best, curve


def fit_policy(model: GuideModel, cfg: TrainConfig, objective: _Objective, show_progress: bool) -> dict[str, Any]:
    """The policy phase: the VAE alone, on the frozen selected backbone and heads.

    Early stopping selects the backbone and the V/Q heads by the method's score (preference accuracy,
    IGP's value loss), which can peak long before the VAE has learned its proposals (on the fetching
    domains the best step is the first or second evaluation). The VAE reads a detached encoding, so it
    can be trained further on the selected backbone without changing V or Q: the same loss (PGP's
    Q-weighted ELBO with the frozen Q, IGP's ELBO), gradients to the VAE only, ``eval_every`` steps
    between evaluations of its held-out loss (the objective's fixed held-out batch, ``loss_pi``), the best
    VAE weights kept, ``patience`` evaluations without gain end it (or ``steps``)."""
    for p in model.net.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.vae.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    _, parts = heldout_loss(model, objective, cfg)
    best, step, curve = _Best(model.vae, cfg.patience), 0, [dict(step=0, heldout_loss_pi=parts["loss_pi"])]
    best.update(model.vae, parts["loss_pi"], 0)
    model.net.eval()  # the encoding the search will use (no dropout); the VAE trains
    model.vae.train()
    with progress_bar(f"policy {cfg.method}", total=cfg.steps, enabled=show_progress) as bar:
        for step in range(1, cfg.steps + 1):
            loss, _ = objective.step()  # V and Q terms carry no gradient here: only the VAE's term moves
            if not torch.isfinite(loss):
                raise NonFiniteError(f"{cfg.method} policy loss became {float(loss)} at step {step}; lower --lr")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.vae.parameters(), GRAD_CLIP_NORM)
            opt.step()
            bar.advance(1)
            if step % cfg.eval_every and step != cfg.steps:
                continue
            _, parts = heldout_loss(model, objective, cfg)
            model.net.eval()
            curve.append(dict(step=step, heldout_loss_pi=parts["loss_pi"]))
            if best.update(model.vae, parts["loss_pi"], step):
                break
    model.vae.load_state_dict(best.state)
    for p in model.net.parameters():
        p.requires_grad_(True)
    model.eval()
    return dict(policy_best_step=best.step, policy_steps_run=step, policy_stopped_early=best.stopped_early,
                policy_heldout_loss=best.loss, policy_curve=curve)


def heldout_nonterminal_pairs(ds: HistoryBatch, rows: np.ndarray, cfg: TrainConfig) -> Pairs | None:
    """The fixed held-out PGP pairs without a terminal node (``acc_nt``, every method's yard stick beside
    ``acc``); None when the held-out episodes have no non-terminal success node."""
    try:
        return PairSampler(ds, rows, "pgp", 0.5, np.random.default_rng(cfg.seed + EVAL_NONTERMINAL_SEED),
                           nonterminal=True).sample(cfg.heldout_pairs)
    except UserError:
        return None


def train_model(ds: HistoryBatch, cfg: TrainConfig, action_sampler: ActionSampler, out_dir: str | Path | None = None,
                progress: bool = False, action_low=None, action_high=None, dataset_path: str | None = None,
                policy_filter=None) -> TrainResult:
    """Train one guide (``cfg.method``) on ``ds``; save it to ``out_dir`` (with curves) if given.
    ``action_sampler``: uniform actions of the kind the policy proposes; ``policy_filter``: which actions
    are of that kind (see ``make_objective``)."""
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    model = GuideModel(net_config_for(ds, cfg.net))
    split = split_rows(ds, cfg)
    # the common yard stick of every method: held-out PGP pairs (all rules)
    eval_pairs = PairSampler(ds, split.heldout, "pgp", 0.5, np.random.default_rng(cfg.seed + EVAL_PAIRS_SEED)).sample(
        cfg.heldout_pairs)
    eval_nonterminal = heldout_nonterminal_pairs(ds, split.heldout, cfg)
    objective = make_objective(model, ds, cfg, split, action_sampler, rng, gen, policy_filter)
    start = time.perf_counter()
    policy: dict[str, Any] = {}

    def save(best: _Best, curve: list, final: dict | None = None) -> Checkpoint:
        model.load_state_dict(best.state)
        model.eval()
        stop = dict(steps_cap=cfg.steps, steps_run=best.last_step, stopped_early=best.stopped_early, **policy)
        return _save(model, cfg, ds, split.train, out_dir, action_low, action_high, dataset_path, curve, best.step, final,
                     stop, start)

    best, curve = fit(model, ds, cfg, objective, eval_pairs, progress, on_non_finite=lambda b, c: save(b, c),
                      eval_nonterminal=eval_nonterminal)
    model.load_state_dict(best.state)
    model.eval()
    policy.update(fit_policy(model, cfg, objective, progress) if cfg.policy_phase else {})
    best.state = {k: v.clone() for k, v in model.state_dict().items()}  # the selected backbone with its VAE
    final = pair_accuracy(model, ds, eval_pairs, nonterminal=eval_nonterminal)
    final["heldout_is_train"] = float(split.heldout_is_train)
    ck = save(best, curve, final)
    return TrainResult(checkpoint=ck, curve=curve, seconds=ck.extra["seconds"], best_step=best.step, heldout=final,
                       steps_run=best.last_step, stopped_early=best.stopped_early,
                       policy={k: v for k, v in policy.items() if k != "policy_curve"})


def _save(model, cfg, ds, train_ids, out_dir, action_low, action_high, dataset_path, curve, best_step, final=None,
          stop=None, start=None):
    """The checkpoint of the trained ``model`` (calibrated here), saved to ``out_dir`` if given. Its extra
    table records the training's wall seconds since ``start`` (calibration included), so that the model
    and the time it took are one save. A folder whose weights match its config is a finished model
    (``checkpoint.is_complete``; ``partB.pipeline`` reuses it), so an earlier model is discarded
    first and the curve is written before the checkpoint: a stop anywhere leaves either the
    new model with its curve or an unfinished folder, never a model beside another model's curve."""
    calibration = calibrate(model, ds, train_ids, cfg.method, seed=cfg.seed,
                            nonterminal=cfg.value_pairs == "nonterminal")
    seconds = {} if start is None else {"seconds": time.perf_counter() - start}
    dataset_info = dict(ds.meta, summary=ds.summary())
    if dataset_path is not None:
        dataset_info["path"] = str(dataset_path)
    ck = Checkpoint(method=cfg.method, model=model, train=cfg.to_dict(), dataset=dataset_info, calibration=calibration,
                    action_low=list(action_low if action_low is not None else []),
                    action_high=list(action_high if action_high is not None else []),
                    extra=dict(best_step=best_step, heldout=final or {}, **(stop or {}), **seconds))
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        discard(out_dir)
        atomic_write_text(out_dir / "curve.json", json.dumps(curve, indent=1))
        if curve:
            plot_curve(curve, out_dir / "training_curve.png", title=f"{cfg.method} training")
        save_checkpoint(ck, out_dir)
    return ck


def plot_curve(curve: list[dict[str, float]], path: str | Path, title: str = "training") -> Path:
    """Loss (train and held-out) and held-out preference accuracy against gradient steps, as one PNG."""
    steps = [c["step"] for c in curve]
    fig, (ax1, ax2) = new_figure(1, 2, size=(9, 3.4))
    ax1.plot(steps, [c["train_loss"] for c in curve], label="train")
    ax1.plot(steps, [c["heldout_loss"] for c in curve], label="held-out")
    ax1.set_xlabel("gradient step")
    ax1.set_ylabel("loss")
    ax1.legend()
    ax1.set_title(title)
    for key, label in (("acc", "all strict pairs"), ("acc_sf", "success vs failure"), ("acc_steps", "fewer steps to goal"),
                       ("acc_nt", "non-terminal pairs (selection)")):
        ax2.plot(steps, [c.get(key, float("nan")) for c in curve], label=label)
    ax2.axhline(0.5, color="grey", lw=0.8, ls=":")
    ax2.set_xlabel("gradient step")
    ax2.set_ylabel("held-out preference accuracy of V")
    ax2.set_ylim(0, 1)
    ax2.legend(fontsize=8)
    return save_figure(fig, path)

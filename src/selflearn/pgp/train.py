"""Training of the three learned guides from one ``HistoryDataset`` (SPEC B.5, B.6, B.8).

* ``pgp``:    Preference-V and Preference-Q, one backbone, Bradley-Terry loss on pairs of all three rules
              (``pgp.preferences``), plus the Q-weighted VAE (N uniform actions per success history,
              weights softmax(Q / tau), the backbone encoding detached so the VAE does not move its own
              target Q).
* ``sf-pgp``: the same with success-vs-failure pairs only (rule 1).
* ``igp``:    imitation-guided (AlphaGo style): V = sigmoid(head) regressed by MSE on the 0/1 outcome of
              the executed episodes (every node of an executed episode gets its episode's outcome), and
              the VAE trained by the plain ELBO on the actions of success histories. The backbone is
              shared by value and policy and trained by both (its value data alone is a few hundred nodes).

One gradient step of PGP, top to bottom (``_pgp_step``):
    pairs (h_i, h_j, y) ~ PairSampler                                   y = P(h_i preferred to h_j)
    z = backbone(goal, history)                                         causal: z_t for every prefix
    L_V = CE(softmax(V(h_i), V(h_j)), (y, 1 - y))                       Bradley-Terry on V (slide 12)
    L_Q = CE(softmax(Q(h_i-1, a_i), Q(h_j-1, a_j)), (y, 1 - y))         and on Q of the action into the node
    a_1..a_N ~ U(A);  w = softmax(Q(h, a_n) / tau)                      self-normalised weights (slide 15-16)
    L_pi = sum_n w_n [0.5 ||a_n - dec(h, u_n)||^2 + beta KL(q(u|h,a_n) || N(0,I))]
    minimise L_V + L_Q + L_pi with AdamW

The preference scores are unbounded logits with an arbitrary offset (Bradley-Terry is shift invariant),
while POMCPOW adds values to rewards. After training, ``V`` is therefore mapped to a success
probability by a monotone two-parameter logistic fit (Platt scaling, ``a > 0``) on the executed
episodes' nodes, the same targets IGP regresses on; the guide values a node by ``value_scale * p``
(default 100, the goal reward). The ranking the preferences learned is kept unchanged.

Early stopping (ref): every ``eval_every`` steps the method's own loss on a fixed held-out set (whole
planning episodes held out) is measured; the best weights are kept and training stops after
``patience`` evaluations without improvement. The preference accuracy of V on held-out PGP pairs (all
strict pairs, rule-1 pairs, rule-3 pairs) is recorded for every method, IGP included, as the common yard
stick of the training curves.

CPU defaults (``TrainConfig()``) versus the reference (``TrainConfig.reference()``, SPEC B.5/B.6):
width 64 / 1 layer / feed-forward 256 instead of 128 / 3 / 512 (inside the search every new node costs
one token through every layer, and on a CPU core a layer costs about 45 us per node, so one layer
keeps a guided simulation within a few times an unguided one); 128 pairs per step instead of batch
4096; lr 1e-3 instead of 1e-4 (fewer steps); 1000 steps; 32 histories x 32 actions for the VAE instead of
64 x 64. Both presets use a VAE decoder standard deviation of 0.1 (``NetConfig.vae_sigma``; see
``pgp.vae`` for why not 1) and clip the gradients of the history network and of the VAE apart.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from selflearn.errors import NonFiniteError, UserError
from selflearn.pgp.checkpoint import METHODS, Checkpoint, save_checkpoint
from selflearn.pgp.dataset import HistoryDataset
from selflearn.pgp.networks import GuideModel, NetConfig, bradley_terry_loss
from selflearn.pgp.preferences import NodePool, Pairs, PairSampler
from selflearn.pgp.vae import elbo_loss, q_weights, weighted_elbo_loss

ActionSampler = Callable[[int, np.random.Generator], np.ndarray]


@dataclass(frozen=True)
class TrainConfig:
    method: str = "pgp"
    steps: int = 1000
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
    patience: int = 6
    seed: int = 0
    net: dict[str, Any] = field(default_factory=dict)  # NetConfig overrides

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UserError(f"unknown method {self.method!r}; choose one of: {', '.join(METHODS)}")
        for name in ("steps", "batch_pairs", "value_batch", "policy_batch", "vae_histories", "vae_actions", "eval_every"):
            if getattr(self, name) < 1:
                raise UserError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (self.tau > 0 and self.lr > 0 and self.beta >= 0):
            raise UserError(f"need tau > 0, lr > 0, beta >= 0; got tau={self.tau}, lr={self.lr}, beta={self.beta}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def reference(cls, method: str = "pgp", **overrides: Any) -> "TrainConfig":
        """The reference code's light-dark settings (SPEC B.5/B.6): width 128, 3 layers, ff 512, lr 1e-4,
        batch 4096 (2048 pairs), 64 x 64 VAE samples, early stopping."""
        net = dict(d_model=128, n_layers=3, n_heads=1, d_ff=512, dropout=0.1, head_hidden=128, vae_hidden=256)
        base = cls(method=method, steps=20000, batch_pairs=2048, value_batch=2048, policy_batch=2048, vae_histories=64,
                   vae_actions=64, lr=1e-4, eval_every=250, patience=8, net=net)
        return replace(base, **overrides)


def net_config_for(ds: HistoryDataset, overrides: dict[str, Any]) -> NetConfig:
    horizon = int(ds.meta.get("horizon", ds.max_steps))
    max_len = max(horizon, ds.max_steps) + 2  # goal + o_0 + steps
    return NetConfig(**{**dict(obs_dim=ds.obs_dim, act_dim=ds.act_dim, goal_dim=ds.goal_dim, max_len=max_len), **overrides})


# ---- batches ----------------------------------------------------------------------------------------
def _encode_nodes(model: GuideModel, ds: HistoryDataset, hist: np.ndarray, t: np.ndarray):
    """z_t (node), z_{t-1} (its parent, where a_t was chosen) and a_t for nodes (hist, t), t >= 1."""
    T = int(t.max())
    g, a, o = ds.gather(hist, T)
    z = model.net.encode(torch.from_numpy(g), torch.from_numpy(a), torch.from_numpy(o))  # (B, T+2, d)
    idx = torch.arange(len(hist))
    tt = torch.from_numpy(t)
    return z[idx, tt + 1], z[idx, tt], torch.from_numpy(a)[idx, tt]


def pair_scores(model: GuideModel, ds: HistoryDataset, pairs: Pairs):
    """(V_i, V_j, Q_i, Q_j, z_parent, success) for a batch of pairs, one backbone pass."""
    hist = np.concatenate([pairs.hist_i, pairs.hist_j])
    t = np.concatenate([pairs.t_i, pairs.t_j])
    z_t, z_prev, a_t = _encode_nodes(model, ds, hist, t)
    v = model.net.value(z_t)
    q = model.net.q_value(z_prev, a_t)
    n = len(pairs)
    return v[:n], v[n:], q[:n], q[n:], z_prev, ds.h_success[hist]


def _pgp_vae_loss(model: GuideModel, cond: torch.Tensor, cfg: TrainConfig, action_sampler: ActionSampler,
                  rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
    K, N = cond.shape[0], cfg.vae_actions
    actions = torch.from_numpy(np.asarray(action_sampler(K * N, rng), np.float32).reshape(K, N, -1))
    cond_e = cond.detach()[:, None, :].expand(K, N, cond.shape[-1])
    with torch.no_grad():
        w = q_weights(model.net.q_value(cond_e, actions), cfg.tau)  # w_n = softmax(Q(h, a_n) / tau)
    eps = torch.randn(K, N, model.vae.latent_dim, generator=gen)
    return weighted_elbo_loss(model.vae, cond_e, actions, eps, w, cfg.beta)


def _pgp_step(model, ds, sampler: PairSampler, cfg: TrainConfig, action_sampler, rng, gen, pairs: Pairs | None = None):
    pairs = pairs if pairs is not None else sampler.sample(cfg.batch_pairs)
    y = torch.from_numpy(pairs.y)
    v_i, v_j, q_i, q_j, z_prev, success = pair_scores(model, ds, pairs)
    loss_v = bradley_terry_loss(v_i, v_j, y)  # P(h_i > h_j) = softmax(V(h_i), V(h_j))
    loss_q = bradley_terry_loss(q_i, q_j, y)  # the same preference on Q(h_{t-1}, a_t)
    sel = np.flatnonzero(success)[: cfg.vae_histories]  # decision points on success histories
    loss_pi = _pgp_vae_loss(model, z_prev[torch.from_numpy(sel)], cfg, action_sampler, rng, gen)
    return loss_v + loss_q + loss_pi, dict(loss_v=loss_v.item(), loss_q=loss_q.item(), loss_pi=loss_pi.item())


class _IGPSampler:
    """Nodes of executed episodes (value targets = episode outcome) and of success histories (imitation)."""

    def __init__(self, ds: HistoryDataset, hist_ids: np.ndarray, rng: np.random.Generator):
        ids = np.asarray(hist_ids, dtype=np.int64)
        self.value_pool = NodePool(ds, ids[ds.h_executed[ids]])
        self.policy_pool = NodePool(ds, ids[ds.h_success[ids]])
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
    target = torch.from_numpy(ds.h_success[vh].astype(np.float32))
    loss_v = F.mse_loss(torch.sigmoid(model.net.value(z_t[:n])), target)  # (V(h) - 1[success])^2
    eps = torch.randn(len(ph), model.vae.latent_dim, generator=gen)
    loss_pi = elbo_loss(model.vae, z_prev[n:], a_t[n:], eps, cfg.beta)  # imitate a_t on success histories
    return loss_v + loss_pi, dict(loss_v=loss_v.item(), loss_pi=loss_pi.item())


# ---- evaluation -------------------------------------------------------------------------------------
@torch.no_grad()
def pair_accuracy(model: GuideModel, ds: HistoryDataset, pairs: Pairs, chunk: int = 512) -> dict[str, float]:
    """Accuracy of V on strict pairs: all, success-vs-failure (rule 1), success-vs-success (rule 3)."""
    was = model.training
    model.eval()
    vi, vj = [], []
    for s in range(0, len(pairs), chunk):
        part = Pairs(*(x[s:s + chunk] for x in (pairs.hist_i, pairs.t_i, pairs.hist_j, pairs.t_j, pairs.y)))
        a, b, *_ = pair_scores(model, ds, part)
        vi.append(a); vj.append(b)
    model.train(was)
    v_i, v_j = torch.cat(vi).numpy(), torch.cat(vj).numpy()
    y = pairs.y
    both = ds.h_success[pairs.hist_i] & ds.h_success[pairs.hist_j]
    right = (v_i > v_j) == (y > 0.5)
    out = {}
    for name, mask in (("acc", y != 0.5), ("acc_sf", (y != 0.5) & ~both), ("acc_steps", (y != 0.5) & both)):
        out[name] = float(right[mask].mean()) if mask.any() else float("nan")
    return out


@torch.no_grad()
def calibrate(model: GuideModel, ds: HistoryDataset, hist_ids: np.ndarray, method: str, max_nodes: int = 20000,
              seed: int = 0) -> dict[str, float]:
    """Monotone map p = sigmoid(a V + b), a > 0, fitted on executed-episode nodes (identity for IGP)."""
    if method == "igp":
        return {"a": 1.0, "b": 0.0}
    ids = np.asarray(hist_ids, dtype=np.int64)
    h, t = ds.nodes(ids[ds.h_executed[ids]])
    if len(h) > max_nodes:
        pick = np.random.default_rng(seed).choice(len(h), max_nodes, replace=False)
        h, t = h[pick], t[pick]
    y = ds.h_success[h].astype(np.float64)
    if len(h) == 0 or y.min() == y.max():  # nothing to fit: keep the ranking, centred
        return {"a": 1.0, "b": 0.0}
    model.eval()
    v = torch.cat([model.net.value(_encode_nodes(model, ds, h[s:s + 512], t[s:s + 512])[0]) for s in range(0, len(h), 512)])
    v = v.double()
    log_a = torch.zeros((), dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    yt = torch.from_numpy(y)
    opt = torch.optim.LBFGS([log_a, b], max_iter=200, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        with torch.enable_grad():
            loss = F.binary_cross_entropy_with_logits(log_a.exp() * v + b, yt) + 1e-4 * log_a**2
            loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    a_val, b_val = float(log_a.exp()), float(b)
    if not (math.isfinite(a_val) and math.isfinite(b_val)):
        return {"a": 1.0, "b": 0.0}
    return {"a": a_val, "b": b_val}


# ---- the loop ---------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    checkpoint: Checkpoint
    curve: list[dict[str, float]]
    seconds: float
    best_step: int
    heldout: dict[str, float]


def train_model(ds: HistoryDataset, cfg: TrainConfig, action_sampler: ActionSampler, out_dir: str | Path | None = None,
                progress: bool = False, action_low=None, action_high=None, dataset_path: str | None = None) -> TrainResult:
    """Train one guide (``cfg.method``) on ``ds``; save it to ``out_dir`` (with curves) if given."""
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    net_cfg = net_config_for(ds, cfg.net)
    model = GuideModel(net_cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    train_ids, held_ids = ds.episode_split(cfg.heldout_fraction, cfg.seed)
    if not ds.h_success[train_ids].any():  # the held-out episodes hold every success: train on everything
        train_ids = np.arange(ds.n_histories)
    if len(held_ids) == 0 or not ds.h_success[held_ids].any():
        held_ids = train_ids  # too little data to hold any out: measure on training data (recorded below)
    heldout_is_train = held_ids is train_ids

    # the common yard stick: held-out PGP pairs (all rules)
    eval_pairs = PairSampler(ds, held_ids, "pgp", 0.5, np.random.default_rng(cfg.seed + 1)).sample(cfg.heldout_pairs)
    if cfg.method in ("pgp", "sf-pgp"):
        rule = "pgp" if cfg.method == "pgp" else "sf-pgp"
        sampler = PairSampler(ds, train_ids, rule, cfg.success_pair_prob, rng)
        held_batch = PairSampler(ds, held_ids, rule, cfg.success_pair_prob, np.random.default_rng(cfg.seed + 2)).sample(
            min(cfg.heldout_pairs, 4 * cfg.batch_pairs))

        def step_fn(batch=None, g=gen, r=rng):
            return _pgp_step(model, ds, sampler, cfg, action_sampler, r, g, batch)
    else:
        sampler = _IGPSampler(ds, train_ids, rng)
        held_sampler = _IGPSampler(ds, held_ids, np.random.default_rng(cfg.seed + 2))
        held_batch = held_sampler.sample(4 * cfg.value_batch, 4 * cfg.policy_batch)

        def step_fn(batch=None, g=gen, r=rng):
            return _igp_step(model, ds, sampler, cfg, g, batch)

    def heldout_loss() -> float:
        model.eval()
        with torch.no_grad():
            loss, _ = step_fn(held_batch, torch.Generator().manual_seed(cfg.seed + 3), np.random.default_rng(cfg.seed + 3))
        model.train()
        return float(loss)

    curve: list[dict[str, float]] = []
    best = (math.inf, 0, {k: v.clone() for k, v in model.state_dict().items()})
    bad_evals, running, start = 0, [], time.perf_counter()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn(f"[bold]train {cfg.method}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("loss {task.fields[loss]:.3f} held-out acc {task.fields[acc]:.3f}"), TimeElapsedColumn(),
                  TextColumn("eta"), TimeRemainingColumn(), disable=not progress) as bar:
        task = bar.add_task("train", total=cfg.steps, loss=float("nan"), acc=float("nan"))
        model.train()
        for step in range(1, cfg.steps + 1):
            loss, parts = step_fn()
            if not torch.isfinite(loss):
                model.load_state_dict(best[2])
                if out_dir is not None:
                    _save(model, cfg, ds, train_ids, out_dir, action_low, action_high, dataset_path, curve, best[1])
                raise NonFiniteError(f"{cfg.method} training loss became {float(loss)} at step {step}; "
                                     f"kept the best weights (step {best[1]}); lower --lr")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)  # clipped apart, so the VAE's larger
            torch.nn.utils.clip_grad_norm_(model.vae.parameters(), 1.0)  # loss scale cannot shrink V/Q's steps
            opt.step()
            running.append(loss.item())
            if step % cfg.eval_every == 0 or step == cfg.steps:
                held = heldout_loss()
                acc = pair_accuracy(model, ds, eval_pairs)
                curve.append(dict(step=step, train_loss=float(np.mean(running)), heldout_loss=held, **acc, **parts,
                                  seconds=time.perf_counter() - start))
                running = []
                bar.update(task, loss=held, acc=acc["acc"])
                if held < best[0] - 1e-4:
                    best, bad_evals = (held, step, {k: v.clone() for k, v in model.state_dict().items()}), 0
                else:
                    bad_evals += 1
                    if bad_evals >= cfg.patience:
                        bar.update(task, completed=cfg.steps)
                        break
            bar.update(task, advance=1)
    model.load_state_dict(best[2])
    model.eval()
    final = pair_accuracy(model, ds, eval_pairs)
    final["heldout_is_train"] = float(heldout_is_train)
    ck = _save(model, cfg, ds, train_ids, out_dir, action_low, action_high, dataset_path, curve, best[1], final)
    return TrainResult(checkpoint=ck, curve=curve, seconds=time.perf_counter() - start, best_step=best[1], heldout=final)


def _save(model, cfg, ds, train_ids, out_dir, action_low, action_high, dataset_path, curve, best_step, final=None):
    calibration = calibrate(model, ds, train_ids, cfg.method, seed=cfg.seed)
    dataset_info = dict(ds.meta, summary=ds.summary())
    if dataset_path is not None:
        dataset_info["path"] = str(dataset_path)
    ck = Checkpoint(method=cfg.method, model=model, train=cfg.to_dict(), dataset=dataset_info, calibration=calibration,
                    action_low=list(action_low if action_low is not None else []),
                    action_high=list(action_high if action_high is not None else []),
                    extra=dict(best_step=best_step, heldout=final or {}))
    if out_dir is not None:
        out_dir = Path(out_dir)
        save_checkpoint(ck, out_dir)
        import json

        (out_dir / "curve.json").write_text(json.dumps(curve, indent=1))
        if curve:
            plot_curve(curve, out_dir / "training_curve.png", title=f"{cfg.method} training")
    return ck


def plot_curve(curve: list[dict[str, float]], path: str | Path, title: str = "training") -> Path:
    """Loss (train and held-out) and held-out preference accuracy against gradient steps, as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [c["step"] for c in curve]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.4))
    ax1.plot(steps, [c["train_loss"] for c in curve], label="train")
    ax1.plot(steps, [c["heldout_loss"] for c in curve], label="held-out")
    ax1.set_xlabel("gradient step"); ax1.set_ylabel("loss"); ax1.legend(); ax1.set_title(title)
    for key, label in (("acc", "all strict pairs"), ("acc_sf", "success vs failure"), ("acc_steps", "fewer steps to goal")):
        ax2.plot(steps, [c.get(key, float("nan")) for c in curve], label=label)
    ax2.axhline(0.5, color="grey", lw=0.8, ls=":")
    ax2.set_xlabel("gradient step"); ax2.set_ylabel("held-out preference accuracy of V"); ax2.set_ylim(0, 1)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

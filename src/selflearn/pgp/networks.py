"""The history network of PGP (CoRL 2023, slides 12-14): one causal transformer backbone over
the goal and the action-observation history, a Preference-V head and a Preference-Q head.

Tokens (one per step, as in the reference code): token 0 is the goal, token 1 is ``(0, o_0)`` and token
t + 1 is the step ``(a_t, o_t)``; each is projected to the model width and given a learned position
embedding. The attention is *causal*, so ``z_t``, the output at token t + 1, depends on the goal and
o_0..o_t, a_1..a_t only:

* ``V(h_t) = v_head(z_t)``                      (Preference-V of the node reached after step t)
* ``Q(h_t, a) = q_head([z_t, a])``              (Preference-Q of taking action a from h_t)

One forward pass over a whole history gives ``z_t`` for every prefix at once (training reads the
positions it needs), and inside the search a child node's encoding is its parent's key/value cache plus
one new token (``encode_step``), which equals encoding the child's whole history (``encode``) up to
float rounding. Dropout is active only in training mode.

Image observations (the fetching domains): when ``NetConfig.obs_image = (channels, height, width)`` is
set, the first channels * height * width floats of each observation are an image (depth and segmentation
planes, row-major) and the rest plain features (the grasp flag); each observation token then goes through
``ImageEncoder``, a small CNN (as the reference: conv layers -> one vector of ``cnn_dim``), before the
token's linear projection. The transformer and the heads are the same. ``obs_image`` is chosen
automatically from the domain (``observation_image`` of its model, see ``pgp.train.net_config_for``).

Actions (issue 28): every action the network reads (the step tokens, the Q head) and every action the
VAE encodes or decodes is normalised per dimension to [-1, 1] over the domain's action box
(``NetConfig.act_low`` / ``act_high``, set from the dataset's meta by ``pgp.train.net_config_for``;
``ActionNorm``), and decoded actions are mapped back, so callers always see the domain's units. A config
without the box (checkpoints saved before) is the identity map: such a model computes what it did.

Reference (ref) light-dark settings: width 128, 3 layers, 1 head, feed-forward 512, dropout 0.1,
history padded to 31 tokens (o_0 + 30 steps) plus the goal token. The CPU defaults in ``NetConfig`` are smaller (see ``pgp.train``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class NetConfig:
    """Shapes of the backbone and heads. ``max_len`` counts tokens: the goal, o_0 and up to max_len-2 steps."""

    obs_dim: int = 2
    act_dim: int = 2
    goal_dim: int = 2
    d_model: int = 64
    n_layers: int = 1
    n_heads: int = 1
    d_ff: int = 256
    dropout: float = 0.1
    max_len: int = 32
    head_hidden: int = 64
    latent_dim: int = 16  # VAE latent (pgp.vae)
    vae_hidden: int = 128
    #: decoder standard deviation, in normalised action units (``act_low``/``act_high`` below: the box is
    #: [-1, 1] per dimension); 0.05 there is light-dark's former 0.1 in its [-2, 2] units (pgp.vae: 1.0
    #: collapses to the mean action)
    vae_sigma: float = 0.05
    obs_image: tuple = ()  # (channels, height, width) of an image at the start of each observation; () = none
    cnn_dim: int = 64  # ImageEncoder output per observation token
    #: the domain's action box: every action the network reads or the VAE decodes is normalised per
    #: dimension to [-1, 1] over it (``ActionNorm``); () = identity (checkpoints saved before issue 28)
    act_low: tuple = ()
    act_high: tuple = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "obs_image", tuple(int(v) for v in self.obs_image))
        object.__setattr__(self, "act_low", tuple(float(v) for v in self.act_low))
        object.__setattr__(self, "act_high", tuple(float(v) for v in self.act_high))
        if self.act_low or self.act_high:
            low, high = np.asarray(self.act_low, float), np.asarray(self.act_high, float)
            if low.shape != (self.act_dim,) or high.shape != (self.act_dim,):
                raise ValueError(f"act_low and act_high need {self.act_dim} numbers each (the action dimension), "
                                 f"got {list(self.act_low)} and {list(self.act_high)}")
            if not (np.isfinite(low).all() and np.isfinite(high).all()) or np.any(low > high):
                raise ValueError(f"act_low {list(self.act_low)} and act_high {list(self.act_high)} must be finite "
                                 f"with low <= high")
        if self.obs_image:
            if len(self.obs_image) != 3 or min(self.obs_image) < 1:
                raise ValueError(f"obs_image must be (channels, height, width), got {self.obs_image}")
            c, h, w = self.obs_image
            if c * h * w > self.obs_dim:
                raise ValueError(f"obs_image {self.obs_image} needs {c * h * w} floats; observations have {self.obs_dim}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["obs_image"] = list(self.obs_image)
        d["act_low"], d["act_high"] = list(self.act_low), list(self.act_high)
        return d

    def action_center_half(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, half width) per action dimension: a_norm = (a - centre) / half. Identity (0, 1) without
        a box; a dimension whose box is a point keeps half width 1 (it is only shifted)."""
        if not self.act_low:
            return np.zeros(self.act_dim), np.ones(self.act_dim)
        low, high = np.asarray(self.act_low, float), np.asarray(self.act_high, float)
        half = (high - low) / 2.0
        return (low + high) / 2.0, np.where(half > 0, half, 1.0)

    @classmethod
    def reference(cls, obs_dim: int = 2, act_dim: int = 2, goal_dim: int = 2, max_len: int = 32) -> "NetConfig":
        """The reference code's light-dark shapes (PGP slides 12-16)."""
        return cls(obs_dim=obs_dim, act_dim=act_dim, goal_dim=goal_dim, d_model=128, n_layers=3, n_heads=1,
                   d_ff=512, dropout=0.1, max_len=max_len, head_hidden=128, latent_dim=16, vae_hidden=256)


class ActionNorm(nn.Module):
    """Per-dimension affine map of actions to the box [-1, 1] (``NetConfig.act_low`` / ``act_high``):
    ``forward(a) = (a - centre) / half``, ``inverse(u) = centre + half * u``. Its tensors are non-persistent
    buffers (the box lives in the config), so the weights file is the same as without it and a checkpoint
    saved before it loads as the identity map."""

    def __init__(self, cfg: "NetConfig"):
        super().__init__()
        centre, half = cfg.action_center_half()
        self.identity = not cfg.act_low
        self.register_buffer("centre", torch.tensor(centre, dtype=torch.float32), persistent=False)
        self.register_buffer("half_width", torch.tensor(half, dtype=torch.float32), persistent=False)

    def forward(self, a: torch.Tensor) -> torch.Tensor:
        return a if self.identity else (a - self.centre) / self.half_width

    def inverse(self, u: torch.Tensor) -> torch.Tensor:
        return u if self.identity else u * self.half_width + self.centre


class CausalBlock(nn.Module):
    """Pre-LayerNorm transformer block with causal self-attention and an explicit key/value cache."""

    def __init__(self, d: int, n_heads: int, d_ff: int, dropout: float):
        super().__init__()
        assert d % n_heads == 0, "d_model must be divisible by n_heads"
        self.d, self.h = d, n_heads
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.ff = nn.Sequential(nn.Linear(d, d_ff), nn.ReLU(), nn.Linear(d_ff, d))  # ReLU as torch.nn.TransformerEncoderLayer
        self.drop = nn.Dropout(dropout)
        self.p = dropout

    def _split(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, d) -> (B, h, T, d/h)
        b, t, _ = x.shape
        return x.view(b, t, self.h, self.d // self.h).transpose(1, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Full causal pass over ``x`` (B, T, d); returns the output and this layer's keys and values."""
        q, k, v = self.qkv(self.ln1(x)).split(self.d, dim=-1)
        att = F.scaled_dot_product_attention(self._split(q), self._split(k), self._split(v), is_causal=True,
                                             dropout_p=self.p if self.training else 0.0)
        x = x + self.drop(self.proj(att.transpose(1, 2).reshape(x.shape)))
        x = x + self.drop(self.ff(self.ln2(x)))
        return x, k, v

    def step(self, x: torch.Tensor, k_past: torch.Tensor, v_past: torch.Tensor):
        """One new token ``x`` (B, 1, d) attending to the cached keys/values (B, T, d) and itself."""
        q, k, v = self.qkv(self.ln1(x)).split(self.d, dim=-1)
        k_all, v_all = torch.cat([k_past, k], dim=1), torch.cat([v_past, v], dim=1)
        att = F.scaled_dot_product_attention(self._split(q), self._split(k_all), self._split(v_all))
        x = x + self.proj(att.transpose(1, 2).reshape(x.shape))
        x = x + self.ff(self.ln2(x))
        return x, k_all, v_all


class ImageEncoder(nn.Module):
    """Per observation token: the image planes through a small CNN to ``cnn_dim`` features, the plain
    features after the image appended unchanged (the reference's observation encoder, sized for CPU).

    32 x 32 input: conv 5x5/2 (16) -> 16 x 16, conv 3x3/2 (32) -> 8 x 8, conv 3x3/2 (32) -> 4 x 4,
    flatten (512) -> linear (cnn_dim). Works on any (..., obs_dim) batch shape.
    """

    def __init__(self, cfg: "NetConfig"):
        super().__init__()
        c, h, w = cfg.obs_image
        self.shape = (c, h, w)
        self.size = c * h * w
        self.extra = cfg.obs_dim - self.size
        self.conv = nn.Sequential(nn.Conv2d(c, 16, 5, stride=2, padding=2), nn.ReLU(),
                                  nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, c, h, w)).shape[1]
        self.out = nn.Linear(flat, cfg.cnn_dim)
        self.out_dim = cfg.cnn_dim + self.extra

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-1]
        flat = obs.reshape(-1, obs.shape[-1])
        img = flat[:, : self.size].reshape(-1, *self.shape)
        feat = torch.relu(self.out(self.conv(img)))
        return torch.cat([feat, flat[:, self.size:]], dim=-1).reshape(*lead, self.out_dim)


def mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out))


class HistoryNet(nn.Module):
    """Backbone + V head + Q head. ``encode`` for batches of whole histories, ``encode_step`` for one more step."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.goal_in = nn.Linear(cfg.goal_dim, d)
        self.obs_enc = ImageEncoder(cfg) if cfg.obs_image else None
        obs_feat = self.obs_enc.out_dim if self.obs_enc is not None else cfg.obs_dim
        self.step_in = nn.Linear(cfg.act_dim + obs_feat, d)
        self.pos = nn.Parameter(torch.randn(cfg.max_len, d) * 0.02)
        self.blocks = nn.ModuleList(CausalBlock(d, cfg.n_heads, cfg.d_ff, cfg.dropout) for _ in range(cfg.n_layers))
        self.ln_f = nn.LayerNorm(d)
        self.drop = nn.Dropout(cfg.dropout)
        self.v_head = mlp(d, cfg.head_hidden, 1)
        self.q_head = mlp(d + cfg.act_dim, cfg.head_hidden, 1)
        self.act_norm = ActionNorm(cfg)  # actions enter the tokens and the Q head normalised to the box

    # ---- encoding -------------------------------------------------------------------------------
    def obs_features(self, obs: torch.Tensor) -> torch.Tensor:
        """What an observation contributes to its token: the CNN's features for image observations, else itself."""
        return obs if self.obs_enc is None else self.obs_enc(obs)

    def tokens(self, goal: torch.Tensor, act: torch.Tensor, obs: torch.Tensor,
               obs_index: torch.Tensor | None = None) -> torch.Tensor:
        """goal (B, g), act (B, T+1, a), obs (B, T+1, o) (position 0 = (0, o_0)) -> tokens (B, T+2, d).
        With ``obs_index`` (B, T+1), ``obs`` holds distinct observations (U, o) and position p reads
        ``obs[obs_index[p]]``: each distinct image goes through the CNN once (the same tokens)."""
        feat = self.obs_features(obs)
        if obs_index is not None:
            feat = feat[obs_index]
        x = torch.cat([self.goal_in(goal)[:, None], self.step_in(torch.cat([self.act_norm(act), feat], dim=-1))], dim=1)
        return x + self.pos[: x.shape[1]]

    def encode(self, goal: torch.Tensor, act: torch.Tensor, obs: torch.Tensor,
               obs_index: torch.Tensor | None = None) -> torch.Tensor:
        """Encodings (B, T+2, d) of every prefix: index t + 1 is z_t of h_t (index 0 is the goal alone).
        ``obs_index``: see :meth:`tokens`."""
        if act.shape[1] + 1 > self.cfg.max_len:
            raise ValueError(f"history of {act.shape[1] - 1} steps exceeds max_len {self.cfg.max_len} - 2")
        x = self.drop(self.tokens(goal, act, obs, obs_index))
        for block in self.blocks:
            x, _, _ = block(x)
        return self.ln_f(x)

    def encode_with_cache(self, goal: torch.Tensor, act: torch.Tensor, obs: torch.Tensor):
        """Like ``encode`` for one batch, also returning the per-layer (keys, values) cache."""
        x = self.tokens(goal, act, obs)
        cache = []
        for block in self.blocks:
            x, k, v = block(x)
            cache.append((k, v))
        return self.ln_f(x), cache

    def encode_step(self, cache: list[tuple[torch.Tensor, torch.Tensor]], act: torch.Tensor, obs: torch.Tensor):
        """Add one step ``(a_t, o_t)`` (B, a), (B, o) to a cached prefix; returns (z_t (B, d), new cache).

        The new cache holds fresh tensors, so the parent's cache stays valid for its other children.
        """
        t = cache[0][0].shape[1]
        if t >= self.cfg.max_len:
            raise ValueError(f"history exceeds max_len {self.cfg.max_len} tokens")
        x = (self.step_in(torch.cat([self.act_norm(act), self.obs_features(obs)], dim=-1)) + self.pos[t])[:, None]
        new_cache = []
        for block, (k, v) in zip(self.blocks, cache):
            x, k, v = block.step(x, k, v)
            new_cache.append((k, v))
        return self.ln_f(x[:, 0]), new_cache

    # ---- heads ----------------------------------------------------------------------------------
    def value(self, z: torch.Tensor) -> torch.Tensor:
        """V(h) from encodings z (..., d) -> (...)."""
        return self.v_head(z).squeeze(-1)

    def q_value(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Q(h, a) from encodings z (..., d) and actions a (..., act_dim, the domain's units) -> (...)."""
        return self.q_head(torch.cat([z, self.act_norm(a)], dim=-1)).squeeze(-1)


def bradley_terry_loss(f_i: torch.Tensor, f_j: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the Bradley-Terry preference model (PGP slide 12).

    P(h_i > h_j) = softmax(f(h_i), f(h_j))_0 = exp f_i / (exp f_i + exp f_j) = sigmoid(f_i - f_j);
    loss = -[y log P(h_i > h_j) + (1 - y) log P(h_j > h_i)], y = 1 (i preferred), 0 (j preferred), 0.5 (tie).
    """
    logits = torch.stack([f_i, f_j], dim=-1)
    target = torch.stack([y, 1.0 - y], dim=-1)
    return -(target * F.log_softmax(logits, dim=-1)).sum(-1).mean()


class GuideModel(nn.Module):
    """Everything a learned guide needs: the history network (backbone, V and Q heads) and the action VAE
    conditioned on the backbone's encoding ``z_h``."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        from selflearn.pgp.vae import ActionVAE

        self.cfg = cfg
        self.net = HistoryNet(cfg)
        self.vae = ActionVAE(cfg.d_model, cfg.act_dim, cfg.latent_dim, cfg.vae_hidden, cfg.vae_sigma,
                             norm=ActionNorm(cfg))


class FastEncoder:
    """Inference copy of a trained ``GuideModel`` in float32 numpy, for single nodes inside the search.

    A tree asks for one node at a time, where torch's per-call overhead (about 0.2 ms for one token
    through two layers) dominates; the same arithmetic in numpy takes a fraction of that. ``start(goal)``
    encodes the goal token, ``step(state, a, o)`` adds one token; a state is ``(z, [keys|values (t, 2d)
    per layer])``.
    The results equal ``HistoryNet.encode`` up to float32 rounding (tested). Heads: ``value(z)``,
    ``q_value(z, A)``, ``decode(z, U)`` for the VAE.
    """

    def __init__(self, model: "GuideModel"):
        sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
        cfg = model.cfg
        self.cfg, self.d, self.h = cfg, cfg.d_model, cfg.n_heads
        self.dh = self.d // self.h
        self.scale = np.float32(1.0 / np.sqrt(self.dh))
        self.inv_d = 1.0 / self.d
        self.goal_w, self.goal_b = sd["net.goal_in.weight"].T.copy(), sd["net.goal_in.bias"]
        self.step_w, self.step_b = sd["net.step_in.weight"].T.copy(), sd["net.step_in.bias"]
        self.pos = sd["net.pos"]
        self.layers = []
        for i in range(cfg.n_layers):
            p = f"net.blocks.{i}."
            # fold each LayerNorm's affine (g, b) into the linear layer after it: (n g + b) W + c = n (g W) + (b W + c)
            g1, b1 = sd[p + "ln1.weight"], sd[p + "ln1.bias"]
            g2, b2 = sd[p + "ln2.weight"], sd[p + "ln2.bias"]
            w_qkv, c_qkv = sd[p + "qkv.weight"].T, sd[p + "qkv.bias"]
            w_ff1, c_ff1 = sd[p + "ff.0.weight"].T, sd[p + "ff.0.bias"]
            w_q, c_q = g1[:, None] * w_qkv, b1 @ w_qkv + c_qkv
            w_q[:, : self.d] *= self.scale  # fold the attention scale 1/sqrt(d_head) into the queries
            c_q[: self.d] *= self.scale
            self.layers.append(dict(
                qkv=(w_q.astype(np.float32), c_q.astype(np.float32)),
                proj=(sd[p + "proj.weight"].T.copy(), sd[p + "proj.bias"]),
                ff1=((g2[:, None] * w_ff1).astype(np.float32), (b2 @ w_ff1 + c_ff1).astype(np.float32)),
                ff2=(sd[p + "ff.2.weight"].T.copy(), sd[p + "ff.2.bias"])))
        self.ln_f = (sd["net.ln_f.weight"], sd["net.ln_f.bias"])
        self.v = [(sd[f"net.v_head.{j}.weight"].T.copy(), sd[f"net.v_head.{j}.bias"]) for j in (0, 2, 4)]
        self.q = [(sd[f"net.q_head.{j}.weight"].T.copy(), sd[f"net.q_head.{j}.bias"]) for j in (0, 2, 4)]
        self.dec = [(sd[f"vae.dec.{j}.weight"].T.copy(), sd[f"vae.dec.{j}.bias"]) for j in (0, 2, 4)]
        self.empty = [np.zeros((0, 2 * self.d), np.float32) for _ in self.layers]
        centre, half = cfg.action_center_half()  # the action box's normalisation (identity without one)
        self.norm = None if not cfg.act_low else (centre.astype(np.float32), half.astype(np.float32))
        self.obs_enc = model.net.obs_enc  # the CNN of image observations stays in torch (one image per new node)

    def _norm(self, x):
        """LayerNorm without its affine (folded into the next layer): (x - mean) / sqrt(var + 1e-5)."""
        xc = x - x.sum() * self.inv_d
        return xc * np.float32(1.0 / math.sqrt(float(xc.dot(xc)) * self.inv_d + 1e-5))

    def _token(self, x: np.ndarray, cache):
        d, h, dh = self.d, self.h, self.dh
        new = []
        for layer, KV in zip(self.layers, cache):
            qkv = self._norm(x) @ layer["qkv"][0] + layer["qkv"][1]      # q (pre-scaled), k, v of the new token
            KV = np.concatenate([KV, qkv[None, d:]])                     # keys | values of tokens 0..t
            if h == 1:
                s = KV[:, :d] @ qkv[:d]                                  # q . k_j / sqrt(d)
                w = np.exp(s - s.max())
                att = (w @ KV[:, d:]) / w.sum()                          # softmax-weighted values
            else:
                s = np.einsum("hd,thd->ht", qkv[:d].reshape(h, dh), KV[:, :d].reshape(-1, h, dh))
                w = np.exp(s - s.max(-1, keepdims=True))
                w /= w.sum(-1, keepdims=True)
                att = np.einsum("ht,thd->hd", w, KV[:, d:].reshape(-1, h, dh)).reshape(d)
            x = x + (att @ layer["proj"][0] + layer["proj"][1])
            f = np.maximum(self._norm(x) @ layer["ff1"][0] + layer["ff1"][1], 0.0)
            x = x + (f @ layer["ff2"][0] + layer["ff2"][1])
            new.append(KV)
        return self._norm(x) * self.ln_f[0] + self.ln_f[1], new

    def start(self, goal: np.ndarray):
        """State after the goal token alone."""
        x = np.asarray(goal, np.float32) @ self.goal_w + self.goal_b + self.pos[0]
        return self._token(x.astype(np.float32), self.empty)

    def step(self, state, a: np.ndarray, o: np.ndarray):
        """State after one more token (a, o); the parent's state is left untouched."""
        t = state[1][0].shape[0]
        if t >= self.cfg.max_len:
            raise ValueError(f"history exceeds max_len {self.cfg.max_len} tokens")
        o = np.asarray(o, np.float32).ravel()
        if self.obs_enc is not None:
            with torch.no_grad():
                o = self.obs_enc(torch.from_numpy(o)[None])[0].numpy()
        ao = np.concatenate([self._normalise(np.asarray(a, np.float32).ravel()), o])
        return self._token(ao @ self.step_w + self.step_b + self.pos[t], state[1])

    def encode(self, goal: np.ndarray, acts: np.ndarray, obs: np.ndarray):
        """State of a whole history: acts (T, a) = a_1..a_T, obs (T+1, o) = o_0..o_T."""
        state = self.step(self.start(goal), np.zeros(self.cfg.act_dim, np.float32), obs[0])
        for a, o in zip(acts, obs[1:]):
            state = self.step(state, a, o)
        return state

    def _normalise(self, a: np.ndarray) -> np.ndarray:
        """Actions in the domain's units -> the network's [-1, 1] box units (``ActionNorm``)."""
        return a if self.norm is None else ((a - self.norm[0]) / self.norm[1]).astype(np.float32)

    @staticmethod
    def _mlp(x, layers):
        (w0, b0), (w1, b1), (w2, b2) = layers
        x = np.maximum(x @ w0 + b0, 0.0)
        x = np.maximum(x @ w1 + b1, 0.0)
        return x @ w2 + b2

    def value(self, z: np.ndarray) -> float:
        return float(self._mlp(z, self.v)[..., 0])

    def q_value(self, z: np.ndarray, A: np.ndarray) -> np.ndarray:
        A = self._normalise(np.asarray(A, np.float32).reshape(-1, self.cfg.act_dim))
        return self._mlp(np.concatenate([np.broadcast_to(z, (len(A), self.d)), A], axis=1), self.q)[:, 0]

    def decode(self, z: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Decoded actions in the domain's units (the decoder's box units mapped back)."""
        U = np.asarray(U, np.float32)
        out = self._mlp(np.concatenate([np.broadcast_to(z, (len(U), self.d)), U], axis=1), self.dec)
        return out if self.norm is None else (out * self.norm[1] + self.norm[0]).astype(np.float32)


__all__ = ["NetConfig", "ActionNorm", "ImageEncoder", "HistoryNet", "GuideModel", "FastEncoder", "CausalBlock", "bradley_terry_loss"]

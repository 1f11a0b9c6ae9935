"""The 2D light-dark room of PGP (Ahn et al., CoRL 2023; docs/planning.md), as a POMDP model and a Gymnasium env.

The robot is at an unknown position s = (x, y) and must enter a goal disk it knows.

* Action a = a displacement (dx, dy) with |a| <= 2 (longer ones are scaled back to length 2). The uniform
  action sampler draws it in polar form: length U[0, 2], angle U[-pi, pi]. No motion noise: s' = s + a.
* Observation o = s' + N(0, var(x') I),  var(x) = 0.01 |x - 4|^4 + 0.001   (light at x = 4: std 0.03
  there, 1.6 at x = 0). o_0 is an observation of the start state before the first action.
* Start s_0 ~ U([0, 2] x [3, 5]) and goal centre g ~ U([-2, -1] x [-0.5, 0.5]), both per episode; goal
  radius 0.25. The agent's initial belief is uniform over the start box.
* Reward +100 on entering the goal disk (|s' - g| <= 0.25, then the episode ends), -1 for every other
  step; at most 30 steps; discount 1. Success is judged on the true state.
* (ref) first-step hint: ``sample_action(rng, hint=True)`` draws length U[1, 2] and angle within +-60
  degrees of +x (towards the light), as the reference's sampler does at the first executed step. Off by
  default; the planner's ``first_step_hint`` parameter turns it on.

``LightDark`` is one problem (one goal) implementing :class:`selflearn.plan.model.POMDPModel`;
``LightDarkDomain`` samples problems (registered as the planning domain ``lightdark``, with the PGP
pipeline's time target ``PIPELINE_MINUTES``) and draws its episodes: ``plot_episode`` puts the true path
and the belief particles at ``BELIEF_STEPS`` steps on the room's map (the light band, the goal disk), and
``drawing_record`` is what that picture needs beyond an episode's stored metrics, so that a stored episode
is drawn without planning it again. ``LightDarkEnv`` (``selflearn/LightDark-v0``) is the Gymnasium view:
observation = (o_x, o_y, g_x, g_y), action = Box([-2, 2]^2), info["state"] = the true position.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from selflearn.plan.model import Rollout
from selflearn.plan.registry import DOMAINS

LIGHT_X = 4.0
NOISE_SCALE = 0.01
NOISE_FLOOR = 0.001
MAX_STEP = 2.0
GOAL_RADIUS = 0.25
GOAL_REWARD = 100.0
STEP_REWARD = -1.0
HORIZON = 30
START_LOW, START_HIGH = np.array([0.0, 3.0]), np.array([2.0, 5.0])
GOAL_LOW, GOAL_HIGH = np.array([-2.0, -0.5]), np.array([-1.0, 0.5])
HINT_ANGLE = math.pi / 3  # +-60 degrees
TWO_PI = 2.0 * math.pi
#: the time target of the whole PGP pipeline on light-dark (collect, train, evaluate) on 2 CPU cores, in minutes
PIPELINE_MINUTES = 60
#: the beliefs a trajectory picture shows: this many steps, evenly spaced from b_0 to the last belief
BELIEF_STEPS = 4


def noise_var(x: np.ndarray | float) -> np.ndarray | float:
    """var(x) = 0.01 |x - 4|^4 + 0.001 (per coordinate), the quartic light-dark noise (ref)."""
    return NOISE_SCALE * (x - LIGHT_X) ** 4 + NOISE_FLOOR


class LightDark:
    """One light-dark problem with goal centre ``goal``; see the module docstring for the model."""

    state_dim = 2
    action_dim = 2
    obs_dim = 2
    action_low = np.array([-MAX_STEP, -MAX_STEP])
    action_high = np.array([MAX_STEP, MAX_STEP])

    def __init__(self, goal: np.ndarray | tuple[float, float], goal_radius: float = GOAL_RADIUS,
                 horizon: int = HORIZON, discount: float = 1.0):
        self.goal = np.asarray(goal, dtype=float).reshape(2)
        self.gx, self.gy = float(self.goal[0]), float(self.goal[1])
        self.goal_radius = float(goal_radius)
        self.r2 = self.goal_radius ** 2
        self.horizon = int(horizon)
        self.discount = float(discount)
        self._set_powers(self.horizon)

    def _set_powers(self, depth: int) -> None:
        self._powers = self.discount ** np.arange(depth + 1)                     # gamma^k
        self._cum_powers = np.concatenate([[0.0], np.cumsum(self._powers)])      # sum_{j<k} gamma^j

    # ---- beliefs and observations ---------------------------------------------------------------
    def initial_belief(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """b0: uniform over the start box [0, 2] x [3, 5]."""
        return START_LOW + (START_HIGH - START_LOW) * rng.random((n, 2))

    def initial_observation(self, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return s + math.sqrt(noise_var(float(s[0]))) * rng.standard_normal(2)

    def obs_loglik(self, o: np.ndarray, S: np.ndarray, a: np.ndarray | None, SP: np.ndarray) -> np.ndarray:
        """log N(o; s', var(x') I) for every row of SP (the noise comes from each particle's own state)."""
        var = noise_var(SP[:, 0])
        d2 = np.sum((SP - o) ** 2, axis=1)
        return -0.5 * d2 / var - np.log(TWO_PI * var)

    def obs_lik(self, o: np.ndarray, s: np.ndarray | None, a: np.ndarray | None, sp: np.ndarray) -> float:
        x, y = float(sp[0]), float(sp[1])
        var = NOISE_SCALE * (x - LIGHT_X) ** 4 + NOISE_FLOOR
        dx, dy = float(o[0]) - x, float(o[1]) - y
        return math.exp(-0.5 * (dx * dx + dy * dy) / var) / (TWO_PI * var)

    def observation_proposal(self, o: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """States that could have produced o: o + N(0, var(o_x) I) (used to recover from deprivation)."""
        return o + math.sqrt(noise_var(float(o[0]))) * rng.standard_normal((n, 2))

    # ---- dynamics ----------------------------------------------------------------------------------
    @staticmethod
    def clip_action(a: np.ndarray) -> np.ndarray:
        """Scale a displacement longer than 2 back to length 2 (shorter ones pass unchanged)."""
        a = np.asarray(a, dtype=float).reshape(2)
        n = math.hypot(a[0], a[1])
        return a * (MAX_STEP / n) if n > MAX_STEP else a

    def step(self, s: np.ndarray, a: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float, bool]:
        ax, ay = float(a[0]), float(a[1])
        n = math.hypot(ax, ay)
        if n > MAX_STEP:
            ax, ay = ax * MAX_STEP / n, ay * MAX_STEP / n
        x, y = float(s[0]) + ax, float(s[1]) + ay                       # s' = s + a (no motion noise)
        std = math.sqrt(NOISE_SCALE * (x - LIGHT_X) ** 4 + NOISE_FLOOR)  # quartic noise of s' itself
        e = rng.standard_normal(2)
        sp = np.array((x, y))
        o = np.array((x + std * e[0], y + std * e[1]))                   # o = s' + N(0, var(x') I)
        dx, dy = x - self.gx, y - self.gy
        done = dx * dx + dy * dy <= self.r2
        return sp, o, (GOAL_REWARD if done else STEP_REWARD), done

    def step_batch(self, S: np.ndarray, A: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        A = np.broadcast_to(np.asarray(A, dtype=float), S.shape)
        n = np.hypot(A[:, 0], A[:, 1])
        A = A * np.minimum(1.0, MAX_STEP / np.maximum(n, 1e-300))[:, None]
        SP = S + A
        O = SP + np.sqrt(noise_var(SP[:, 0]))[:, None] * rng.standard_normal(SP.shape)
        done = np.sum((SP - self.goal) ** 2, axis=1) <= self.r2
        return SP, O, np.where(done, GOAL_REWARD, STEP_REWARD), done

    def sample_action(self, rng: np.random.Generator, hint: bool = False) -> np.ndarray:
        """Uniform in polar form (length U[0, 2], angle U[-pi, pi]); with ``hint``, the (ref) first-step hint."""
        u, v = rng.random(2)
        if hint:
            r, th = 1.0 + u, HINT_ANGLE * (2.0 * v - 1.0)
        else:
            r, th = MAX_STEP * u, math.pi * (2.0 * v - 1.0)
        return np.array((r * math.cos(th), r * math.sin(th)))

    def is_success(self, s: np.ndarray) -> bool:
        dx, dy = float(s[0]) - self.gx, float(s[1]) - self.gy
        return dx * dx + dy * dy <= self.r2

    is_terminal = is_success

    def rollout(self, s: np.ndarray, depth: int, rng: np.random.Generator, record: bool = False) -> Rollout:
        """A uniform-random rollout of at most ``depth`` steps, vectorised over time (no motion noise).

        Positions are complex numbers relative to the goal: z_k = (s - g) + sum_{j<=k} r_j e^{i theta_j};
        the rollout ends at the first k with |z_k| <= radius.
        """
        if depth <= 0:
            return Rollout(0.0, 0, False)
        if depth >= len(self._powers):
            self._set_powers(depth)
        u = rng.random(2 * depth)
        disp = (MAX_STEP * u[:depth]) * np.exp(1j * math.pi * (2.0 * u[depth:] - 1.0))  # r e^{i theta}
        z = disp.cumsum()
        z += complex(float(s[0]) - self.gx, float(s[1]) - self.gy)
        hit = (z.real * z.real + z.imag * z.imag) <= self.r2
        k = int(hit.argmax())
        if hit[k]:
            steps, reached = k + 1, True
            value = STEP_REWARD * float(self._cum_powers[k]) + GOAL_REWARD * float(self._powers[k])
        else:
            steps, reached = depth, False
            value = STEP_REWARD * float(self._cum_powers[depth])
        if not record:
            return Rollout(value, steps, reached)
        pos = (z[:steps] + complex(self.gx, self.gy)).view(np.float64).reshape(steps, 2)  # (x, y) rows
        std = np.sqrt(NOISE_SCALE * (pos[:, 0] - LIGHT_X) ** 4 + NOISE_FLOOR)
        obs = pos + std[:, None] * rng.standard_normal((steps, 2))
        rewards = np.full(steps, STEP_REWARD)
        if reached:
            rewards[-1] = GOAL_REWARD
        actions = disp[:steps].view(np.float64).reshape(steps, 2)
        return Rollout(value, steps, reached, actions, obs, rewards)


# ---- drawing -------------------------------------------------------------------------------------------
def drawn_beliefs(episode: Any) -> list[tuple[int, np.ndarray]]:
    """(step, particles) of the beliefs a picture shows: ``BELIEF_STEPS`` evenly spaced ones of an episode's
    b_0 .. b_T (``beliefs`` a list of ParticleBelief), or those a stored episode kept (a dict step ->
    particles); [] when the episode kept none."""
    beliefs = getattr(episode, "beliefs", None)
    if not beliefs:
        return []
    if isinstance(beliefs, dict):
        return sorted((int(t), np.asarray(p, dtype=float)) for t, p in beliefs.items())
    steps = np.unique(np.linspace(0, len(beliefs) - 1, BELIEF_STEPS).round().astype(int))
    return [(int(t), beliefs[t].particles) for t in steps]


def drawing_record(episode: Any) -> dict[str, Any]:
    """What ``plot_episode`` draws of an episode beyond its stored metrics (the ``path``, ``goal``,
    ``success`` and ``steps``): ``{"beliefs": {step: particles}}`` at the steps it shows, rounded like the
    path, as JSON for the results store."""
    return {"beliefs": {str(t): np.round(p, 4).tolist() for t, p in drawn_beliefs(episode)}}


def _draw_room(ax: Any, goal: np.ndarray) -> None:
    """The light band (brighter where the noise is small) and the goal disk."""
    from matplotlib.patches import Circle

    xs, ys = np.linspace(-3, 6, 300), np.linspace(-3, 7, 2)
    light = -np.log(noise_var(xs))[None, :].repeat(2, axis=0)
    ax.imshow(light, extent=(xs[0], xs[-1], ys[0], ys[-1]), origin="lower", aspect="auto", cmap="gray", alpha=0.6)
    ax.add_patch(Circle(tuple(goal), GOAL_RADIUS, color="tab:green", alpha=0.5, label="goal"))
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_xlabel("x (light at x = 4)")
    ax.set_ylabel("y")


def plot_episode(episode: Any, path: Any, title: str | None = None, room: bool = True):
    """The true path and the belief particles at a few steps (``drawn_beliefs``) of an episode (an
    EpisodeResult, or a stored episode with the same fields), on the map of the room (``room``: the light
    band and the goal disk). Without the room it is the plain picture of any domain's episode: the plane
    for 2-D states, the first coordinate against the step otherwise."""
    from selflearn.core.figures import new_figure, pyplot, save_figure

    fig, ax = new_figure(size=(7, 5))
    S = np.asarray(episode.states)
    planar = S.shape[1] >= 2
    if room:
        _draw_room(ax, episode.goal)
    shown = drawn_beliefs(episode)
    for j, (t, P) in enumerate(shown):
        colour = pyplot().get_cmap("autumn")(j / max(len(shown) - 1, 1))
        xy = (P[:, 0], P[:, 1]) if planar else (np.full(len(P), t), P[:, 0])
        ax.scatter(*xy, s=4, color=colour, alpha=0.6, label=f"belief t={t}")
    xy = (S[:, 0], S[:, 1]) if planar else (np.arange(len(S)), S[:, 0])
    ax.plot(*xy, "-o", color="tab:blue", ms=3, label="true path")
    ax.plot(xy[0][0], xy[1][0], "s", color="tab:blue", ms=7)
    if not planar:
        ax.set_xlabel("step")
        ax.set_ylabel("state")
    outcome = f"success in {episode.steps} steps" if episode.success else f"failure after {episode.steps} steps"
    ax.set_title(title or f"seed {episode.seed}: {outcome}")
    ax.legend(loc="upper left", fontsize=7)
    return save_figure(fig, path)


@DOMAINS.register("lightdark", description="PGP's 2-D light-dark room (quartic noise, light at x = 4)",
                  pipeline_minutes=PIPELINE_MINUTES)
class LightDarkDomain:
    """Samples light-dark problems: goal centre U([-2, -1] x [-0.5, 0.5]), start U([0, 2] x [3, 5]); draws
    their episodes (``plot_episode``) from what an evaluation episode stores (``drawing_record``)."""

    name = "lightdark"

    def sample_problem(self, rng: np.random.Generator, **options: Any) -> tuple[LightDark, np.ndarray]:
        goal = GOAL_LOW + (GOAL_HIGH - GOAL_LOW) * rng.random(2)
        start = START_LOW + (START_HIGH - START_LOW) * rng.random(2)
        return LightDark(goal, **options), start

    def plot_episode(self, episode: Any, path: Any, title: str | None = None):
        """The true path and belief particles of an episode on the room's map."""
        return plot_episode(episode, path, title)

    def drawing_record(self, episode: Any) -> dict[str, Any]:
        """What ``plot_episode`` needs of an episode beyond its stored metrics (the beliefs it shows)."""
        return drawing_record(episode)


class LightDarkEnv(gym.Env):
    """Gymnasium view of light-dark: observation (o_x, o_y, g_x, g_y), action (dx, dy) in [-2, 2]^2.

    The episode ends (terminated) on entering the goal (+100), or is truncated after 30 steps (-1 per
    step). ``info`` carries the true ``state``, the ``goal`` and ``is_success``.
    """

    metadata = {"render_modes": []}

    def __init__(self, horizon: int = HORIZON):
        self.horizon = int(horizon)
        big = np.float32(1e6)
        self.observation_space = spaces.Box(-big, big, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-MAX_STEP, MAX_STEP, shape=(2,), dtype=np.float32)
        self._domain = LightDarkDomain()
        self.model: LightDark | None = None
        self.state = np.zeros(2)
        self.t = 0

    def _obs(self, o: np.ndarray) -> np.ndarray:
        return np.concatenate([o, self.model.goal]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.model, self.state = self._domain.sample_problem(self.np_random, horizon=self.horizon)
        self.t = 0
        o = self.model.initial_observation(self.state, self.np_random)
        return self._obs(o), {"state": self.state.copy(), "goal": self.model.goal.copy(), "is_success": False}

    def step(self, action):
        if self.model is None:
            raise RuntimeError("call reset() before step()")
        a = self.model.clip_action(np.asarray(action, dtype=float))
        self.state, o, r, done = self.model.step(self.state, a, self.np_random)
        self.t += 1
        truncated = (not done) and self.t >= self.horizon
        info = {"state": self.state.copy(), "goal": self.model.goal.copy(), "is_success": bool(done)}
        return self._obs(o), float(r), bool(done), bool(truncated), info

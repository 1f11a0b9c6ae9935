"""`selflearn demo` shrunk to seconds: the presets the demo tests put in place of the built-in ones, so that
they run the real code paths (Part A's grid and report, the PGP pipeline, the fetching run) quickly."""

from __future__ import annotations

from selflearn.partB import fetch_demo

from selflearn.partA import presets
from selflearn.partB import pipeline

TINY_GRID = presets.Preset(name="tiny", methods=("dqn",), memories=(("expr", None),), batch_sizes=(8,),
                           explorations=("eg",), rewards=("shaped",), attempts=1, episodes=2, flips=4, max_n=2,
                           pendulum_episodes=2, pendulum_steps=5, test_every=1, test_episodes=1, ou_steps=20,
                           run=dict(learning_starts=4, hidden=(8,)))
TINY_TRAIN = dict(steps=4, eval_every=2, batch_pairs=16, value_batch=16, policy_batch=16, vae_histories=4,
                  vae_actions=4, heldout_pairs=32, net=dict(d_model=16, n_layers=1, n_heads=1, d_ff=32, head_hidden=16,
                                                           vae_hidden=16, latent_dim=4))
FETCH_EPISODES, FETCH_SIMS = 1, 2


def shrink(setattr_, setitem) -> None:
    """Put the tiny presets in place with the given setters (pytest's ``monkeypatch.setattr`` and
    ``setitem``, or plain ones in a child process)."""
    setitem(presets.PRESETS, "quick", TINY_GRID)
    real_quick = pipeline.PipelineConfig.quick

    def tiny_quick(out, **over):
        return real_quick(out=out, episodes=2, collect_sims=6, data_sizes=(2,), eval_sims=(3,), eval_episodes=2,
                          trajectory_sims=3, train=TINY_TRAIN, progress=False, **over)

    setattr_(pipeline.PipelineConfig, "quick", staticmethod(tiny_quick))
    setattr_(fetch_demo, "EPISODES", FETCH_EPISODES)
    setattr_(fetch_demo, "SIMS", FETCH_SIMS)

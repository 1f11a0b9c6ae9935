"""Register the learned planners ``pgp``, ``sf-pgp`` and ``igp`` with the planning evaluator.

The factories are given as ``"module:function"`` strings, so registering imports no torch; the guide
module is imported in the process that first builds a guide. ``register()`` is idempotent; the CLI and
the PGP pipeline's jobs call it, so worker processes know the names too.
"""

from __future__ import annotations

LEARNED_PLANNERS = {
    "pgp": ("selflearn.pgp.guides:pgp_guide", "PGP: Preference-V values new nodes, the Q-weighted VAE proposes actions"),
    "sf-pgp": ("selflearn.pgp.guides:sfpgp_guide", "SF-PGP: PGP trained on success-vs-failure preferences only"),
    "igp": ("selflearn.pgp.guides:igp_guide", "IGP: imitation VAE policy and a value regressed on episode outcomes"),
}


def register() -> None:
    from selflearn.experiments import planning

    for name, (factory, description) in LEARNED_PLANNERS.items():
        if name not in planning.PLANNERS:
            planning.register_planner(name, factory, needs_model=True, description=description,
                                      validator="selflearn.pgp.registry:validate_model")


def validate_model(name: str, model_dir: str) -> None:
    """Load the checkpoint once in the driver: a missing, corrupt or mismatched one is one UserError."""
    from selflearn.pgp.guides import load_guide_checkpoint

    load_guide_checkpoint(model_dir, name)


def plan_episode_job(config: dict) -> dict:
    """``selflearn.experiments.planning.plan_episode_job`` with the learned planners registered (a worker
    process started by spawn has not imported this module otherwise)."""
    from selflearn.experiments import planning

    register()
    return planning.plan_episode_job(config)


def collect_job(config: dict) -> dict:
    """``planning.collect_job`` with the learned planners registered."""
    from selflearn.experiments import planning

    register()
    return planning.collect_job(config)

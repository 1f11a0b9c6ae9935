"""The demo's short fetching run: a few unguided POMCPOW episodes on ``fetch-known`` at a small budget.

``run_fetch_demo(out)`` plans ``episodes`` (``EPISODES`` = 6) paired-seed episodes with the domain's POMCPOW
defaults (``docs/fetching.md``) at ``sims`` (``SIMS`` = 20) simulations per step, executed in
MuJoCo, and writes ``out/report.md`` (the success table, how the episodes ended) and ``out/episode.png``
(the camera and the scene from above at every step of the first episode). The episodes go into the
results store ``out/fetch.sqlite``, so a rerun reuses them. At this budget it takes seconds per episode
on one core; it shows the domain end to end, not the planners' strength (see docs/results/fetch-known/).
"""

from __future__ import annotations

from pathlib import Path

from selflearn.core.fileio import atomic_write_text

DOMAIN = "fetch-known"
EPISODES = 6   # paired seeds 0..5
SIMS = 20      # simulations per step (the domain's default is 100)


def run_fetch_demo(out: str | Path, episodes: int | None = None, sims: int | None = None, seed: int = 0,
                   workers: int = 1, command: str | None = None) -> Path:
    """Run the episodes (resumably), write the report and the picture; returns the report's path."""
    episodes = EPISODES if episodes is None else int(episodes)
    sims = SIMS if sims is None else int(sims)
    from selflearn.envs.fetch.scene import FAILURE_NAMES, global_fields
    from selflearn.partB import evaluator as P
    from selflearn.runs.executor import make_executor
    from selflearn.runs.store import ResultsStore

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = P.parse_params(P.domain_defaults(DOMAIN), sims=sims)
    configs = P.plan_configs(DOMAIN, "pomcpow", [sims], episodes, seed, params)
    with ResultsStore(out / "fetch.sqlite") as store:
        P.evaluate(store, configs, make_executor(workers), show_progress=False)
        rows = P.summarise(store, configs)
    ep = P.trajectory_episode(configs[0])
    picture = P.plot_trajectory(ep, out / "episode.png", title=f"pomcpow, {sims} sims/step, seed {ep.seed}",
                                domain=DOMAIN)
    ended = "success" if ep.success else f"failure ({FAILURE_NAMES[int(global_fields(ep.states[-1])[2])]})"
    lines = [f"# Object fetching ({DOMAIN}), a short run", "",
             f"Made by `{command or 'selflearn demo'}`: {episodes} episodes (seeds {seed}..{seed + episodes - 1}) of "
             f"unguided POMCPOW with the domain's defaults at {sims} simulations per step, 100 particles, executed "
             "in MuJoCo. A small budget to show the domain end to end; the planners' measured sweep is in the "
             "project's docs/results/fetch-known/.", "",
             P.format_table(rows), "",
             f"The first episode (seed {ep.seed}) ended in {ended} after {ep.steps} "
             f"actions; the camera's depth + segmentation and the scene from above at every step:", "",
             f"![episode]({Path(picture).name})", ""]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines))
    return report

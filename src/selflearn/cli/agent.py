"""Commands that use a saved agent: ``selflearn play`` (greedy episodes, optional frames / GIF) and
``selflearn export`` (the greedy policy as an ONNX graph, with its size and onnxruntime latency).

Both go through the public agent API (``selflearn.Agent``). Bad input is one line and exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer

from selflearn.cli.app import app
from selflearn.core.errors import UserError

GIF_MS_PER_FRAME = 50
FRAME_SIZE = 240


def pendulum_frame(theta: float, torque: float | None = None, size: int = FRAME_SIZE) -> np.ndarray:
    """An RGB frame of a pendulum at angle ``theta`` (0 = upright), drawn with pillow (Gymnasium's own
    renderer needs pygame, which selflearn does not depend on)."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (size, size), (255, 255, 255))
    d = ImageDraw.Draw(img)
    c, r = size / 2, size * 0.38
    tip = (c + r * np.sin(theta), c - r * np.cos(theta))
    d.line([(c, c), tip], fill=(204, 77, 77), width=max(3, size // 24))
    d.ellipse([c - 5, c - 5, c + 5, c + 5], fill=(0, 0, 0))
    if torque is not None:
        d.text((6, 6), f"torque {torque:+.2f}", fill=(0, 0, 0))
    return np.asarray(img)


def _frame(env: Any, action: Any) -> np.ndarray | str | None:
    """One frame of ``env`` now: its own rgb_array / ansi render, or the pillow pendulum."""
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    base = env.unwrapped
    if isinstance(base, PendulumEnv):
        return pendulum_frame(float(base.state[0]), float(np.ravel(action)[0]) if action is not None else None)
    try:
        return env.render()
    except Exception as exc:  # noqa: BLE001 - e.g. gymnasium's DependencyNotInstalled (pygame)
        raise UserError(f"cannot render {base.spec.id if base.spec else type(base).__name__}: "
                        f"{str(exc).splitlines()[0]}; --render works for the pendulums and envs that render rgb_array") from None


def write_frames(frames: list[Any], out: Path, overwrite: bool = False) -> list[Path]:
    """Text frames -> frames.txt; RGB frames -> episode.gif (pillow) plus the first frame as PNG, each
    written atomically, in a folder that follows the rule of every output (``core.fileio.claim_output``):
    frames of an earlier play there are replaced only with ``overwrite``."""
    from PIL import Image

    from selflearn.core.fileio import FRAMES, atomic_path, atomic_write_text, claim_output

    with claim_output(out, "--render folder", FRAMES, overwrite=overwrite, fix=_OVERWRITE_FIX):
        out.mkdir(parents=True, exist_ok=True)
        if frames and isinstance(frames[0], str):
            return [atomic_write_text(out / "frames.txt", "\n".join(frames) + "\n")]
        images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
        gif, png = out / "episode.gif", out / "frame_000.png"
        with atomic_path(gif) as tmp:
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=GIF_MS_PER_FRAME,
                           loop=0)
        with atomic_path(png) as tmp:
            images[0].save(tmp, format="PNG")
        return [gif, png]


_OVERWRITE_FIX = "; choose another path, or pass --overwrite to replace it"


@app.command()
def play(
    load: Path = typer.Option(..., help="folder of a saved agent (train/auto --save, Agent.save)"),
    env: Optional[str] = typer.Option(None, help="env to play on (default: the one the agent was trained on)"),
    episodes: int = typer.Option(10, help="greedy episodes"),
    seed: int = typer.Option(0, help="seed of the first episode's reset"),
    render: Optional[Path] = typer.Option(None, help="folder for the first episode's frames (episode.gif and frame_000.png, or frames.txt for bit-flip)"),
    json_out: bool = typer.Option(False, "--json", help="print the statistics as one JSON object"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace the frames of an earlier play in --render"),
) -> None:
    """Run a saved agent greedily and print its return / success statistics."""
    from selflearn.agent import Agent
    from selflearn.core.fileio import FRAMES, check_output
    from selflearn.core.limits import check_seed

    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    check_seed(seed)
    if render is not None:
        check_output(render, "--render folder", FRAMES, overwrite=overwrite, fix=_OVERWRITE_FIX)
    agent = Agent.load(load)
    written: list[Path] = []
    if render is not None:
        play_env = agent.make_env(env, render_mode="rgb_array")
        agent.check_env(play_env)
        obs, _ = play_env.reset(seed=seed)
        frames, action = [], None
        while True:
            frames.append(_frame(play_env, action))
            action = agent.predict(obs)
            obs, _, terminated, truncated, _ = play_env.step(action)
            if terminated or truncated:
                frames.append(_frame(play_env, action))
                break
        written = write_frames(frames, render, overwrite)
    stats = agent.evaluate(env, episodes=episodes, seed=seed)
    stats["agent"] = repr(agent)
    if written:
        stats["frames"] = [str(p) for p in written]
    if json_out:
        sys.stdout.write(json.dumps(stats) + "\n")
        return
    sr = stats["success_rate"]
    print(f"{agent} on {env or agent.env_name}: {episodes} greedy episodes, return {stats['mean_return']:.3f} "
          f"+- {stats['std_return']:.3f}, length {stats['mean_length']:.1f}"
          + ("" if sr is None else f", success rate {100 * sr:.0f}%"))
    for p in written:
        print(f"wrote {p}")


@app.command()
def export(
    load: Path = typer.Option(..., help="folder of a saved agent"),
    out: Path = typer.Option(Path("policy.onnx"), help="ONNX file to write"),
    check: int = typer.Option(1000, help="random observations on which onnxruntime must give agent.predict's actions "
                                         "(0: no check)"),
    json_out: bool = typer.Option(False, "--json", help="print size, latency and check as one JSON object"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing --out file (never a file of a "
                                                              "saved agent or model folder)"),
) -> None:
    """Export a saved agent's greedy policy (goal input, network, action conversion) as an ONNX graph."""
    from selflearn.agent import Agent
    from selflearn.core.fileio import ONNX_FILE, check_output
    from selflearn.rl.export import export_onnx, measure_latency, onnx_inputs, random_observations, session

    if check < 0:
        raise UserError(f"--check must be >= 0 random observations (0 skips the check), got {check}")
    check_output(out, "--out", ONNX_FILE, want="file", overwrite=overwrite, fix=_OVERWRITE_FIX)  # before the load
    agent = Agent.load(load)
    path = export_onnx(agent, out, overwrite=overwrite, what="--out")
    observations = random_observations(agent, max(check, 1), seed=0)
    info: dict[str, Any] = {"file": str(path), "bytes": path.stat().st_size}
    if check > 0:
        got = session(path).run(None, onnx_inputs(agent, observations))[0]
        want = np.stack([agent.predict(o) for o in observations])
        same = np.isclose(got.astype(np.float64), want.astype(np.float64), rtol=0, atol=1e-5).reshape(len(observations), -1).all(axis=1)
        info["check"] = {"observations": check, "same_actions": int(same.sum())}
    latency = measure_latency(path, agent, observations)
    info["latency_us_median"] = 1e6 * latency["median_s"]
    info["latency_us_p99"] = 1e6 * latency["p99_s"]
    if json_out:
        sys.stdout.write(json.dumps(info) + "\n")
        return
    print(f"wrote {path}: {info['bytes'] / 1024:.1f} KiB")
    if check > 0:
        print(f"onnxruntime gives agent.predict's action on {info['check']['same_actions']} of {check} random observations")
    print(f"latency per action (onnxruntime, 1 core, one observation per call): median {info['latency_us_median']:.1f} us, "
          f"p99 {info['latency_us_p99']:.1f} us")

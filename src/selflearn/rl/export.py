"""Export a trained agent's greedy policy as one ONNX graph, for embedded hardware (the ICAART 2020 paper's
conclusion: the self-learning system runs on a robot's own computer). Nothing of torch or selflearn is
needed at inference time: ``onnxruntime`` (or any ONNX runtime) runs the file.

The graph is the whole of ``Agent.predict``, batched:

    inputs   observation [N, *obs shape] float32 (int64 [N] for a Discrete observation);
             desired_goal [N, *goal shape] float32 too for a goal-conditioned (HER) agent
    flatten  reshape to [N, -1] (Discrete: one-hot), as ``gymnasium.spaces.flatten`` does
    scale    a ``scaled`` env's (obs - obs_shift) / obs_scale (below)
    goal     HER: concat(observation, desired_goal); HERGD: concat(observation, discovered goal, known flag)
             with the discovered goal and flag as constants of the graph (zeros and 0 before discovery)
    network  Gemm + Relu per hidden layer (the MLP's own weights), then the output layer:
             DQN/DDQN: argmax_a Q(x, a); DDPG: tanh(mu(x)) in [-1, 1]^d
    convert  the paper's action conversion (``rl/build.py``): 21 torques from low to high (DQN/DDQN on a
             1-D Box), section k of [-1, 1] split into n (DDPG on Discrete(n)), [-1, 1]^d rescaled to a
             Box's bounds (DDPG on a Box), + start of a Discrete action space
    output   action [N] int64 (Discrete env) or [N, *action shape] float32 (Box env)

For an agent of a ``scaled`` env (``selflearn auto``'s observation scaling) the graph takes the inner env's
raw observation and applies ``(obs - obs_shift) / obs_scale`` (in float64, as ``Agent.predict``) before
the network, so a robot feeds what it observes; no other agent normalises its input. Observations that
cannot be flattened inside the graph (MultiDiscrete, Tuple, Dict other than a goal dict, ...) are refused
with one line.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from selflearn.core.errors import UserError
from selflearn.core.fileio import check_input
from selflearn.core.limits import check_whole
from selflearn.rl.observation_checks import observation_checker

OPSET = 17
SUPPORTED = "Box, MultiBinary or Discrete observations (and goal dicts of Box/MultiBinary parts)"


def _onnx():
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        raise UserError("ONNX export needs the onnx package: pip install 'selflearn[export]'") from None
    return onnx, TensorProto, helper, numpy_helper


def _linear_layers(module: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W [out, in], b [out]) of every Linear layer of an ``nn.Sequential`` MLP (ReLU between them)."""
    from torch import nn

    layers = [(m.weight.detach().cpu().numpy().astype(np.float32), m.bias.detach().cpu().numpy().astype(np.float32))
              for m in module.modules() if isinstance(m, nn.Linear)]
    if not layers:
        raise UserError("cannot export: the agent's network has no linear layers")
    return layers


def _policy_network(method: Any) -> tuple[Any, bool]:
    """The network whose output is the greedy action (and whether it is DDPG's tanh actor)."""
    actor = getattr(method, "actor", None)
    if actor is not None:
        return actor, True
    q = getattr(method, "q", None)
    if q is None:
        raise UserError(f"cannot export method {getattr(method, 'name', type(method).__name__)!r}: no q or actor network")
    return q, False


def _check_agent(agent: Any, what: str) -> None:
    """An Agent, by what export reads of it (this layer does not import the API layer above it)."""
    if not (hasattr(agent, "observation_space") and hasattr(getattr(agent, "_trainer", None), "method")):
        raise UserError(f"{what} needs a selflearn Agent (Agent.train(...) or Agent.load(folder)), "
                        f"got {type(agent).__name__}")


def _check_observation_list(obs_batch: Any, what: str) -> list[Any]:
    """A non-empty list (or tuple) of observations; one observation or an empty list is refused."""
    if not isinstance(obs_batch, (list, tuple)) or len(obs_batch) == 0:
        got = "an empty list" if isinstance(obs_batch, (list, tuple)) else type(obs_batch).__name__
        raise UserError(f"{what} must be a list of at least one observation, got {got}")
    return list(obs_batch)


class _Graph:
    """A tiny builder: named nodes and constants."""

    def __init__(self):
        _, self.T, self.h, self.nh = _onnx()
        self.nodes: list[Any] = []
        self.inits: list[Any] = []
        self.n = 0

    def name(self, base: str) -> str:
        self.n += 1
        return f"{base}_{self.n}"

    def const(self, value: np.ndarray, base: str = "c") -> str:
        name = self.name(base)
        self.inits.append(self.nh.from_array(np.asarray(value), name))
        return name

    def op(self, op_type: str, inputs: list[str], base: str | None = None, **attrs: Any) -> str:
        out = self.name(base or op_type.lower())
        self.nodes.append(self.h.make_node(op_type, inputs, [out], **attrs))
        return out


def _flatten_input(g: _Graph, name: str, space: spaces.Space, what: str) -> tuple[Any, str]:
    """(graph input, flat float32 [N, d] tensor) for one observation part."""
    T, h = g.T, g.h
    if isinstance(space, spaces.Discrete):
        vi = h.make_tensor_value_info(name, T.INT64, ["N"])
        shifted = g.op("Sub", [name, g.const(np.array(int(space.start), np.int64))])
        eq = g.op("Equal", [g.op("Unsqueeze", [shifted, g.const(np.array([1], np.int64))]),
                            g.const(np.arange(int(space.n), dtype=np.int64).reshape(1, -1))])
        return vi, g.op("Cast", [eq], to=T.FLOAT)
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):
        shape = list(space.shape)
        vi = h.make_tensor_value_info(name, T.FLOAT, ["N", *shape])
        flat = g.op("Reshape", [name, g.const(np.array([-1, int(np.prod(shape))], np.int64))])
        return vi, flat
    raise UserError(f"cannot export: the {what} space {space} cannot be flattened into the graph's input; "
                    f"export supports {SUPPORTED}")


def build_graph(agent: Any):
    """The ONNX ``ModelProto`` of ``agent``'s greedy policy (see the module docstring)."""
    onnx, T, h, _ = _onnx()
    g = _Graph()
    obs_space = agent.observation_space
    memory = agent._trainer.memory
    mem_name = getattr(memory, "name", agent.config.memory)
    inputs = []
    if isinstance(obs_space, spaces.Dict):
        if mem_name != "her":
            raise UserError(f"cannot export: the observation space {obs_space} cannot be flattened into the graph's input; "
                            f"export supports {SUPPORTED}")
        vi, x = _flatten_input(g, "observation", obs_space["observation"], "observation")
        vg, goal = _flatten_input(g, "desired_goal", obs_space["desired_goal"], "desired_goal")
        inputs += [vi, vg]
        x = g.op("Concat", [x, goal], axis=1)                                   # HER: [observation, desired goal]
    else:
        vi, x = _flatten_input(g, "observation", obs_space, "observation")
        inputs.append(vi)
        affine = agent.observation_scaling
        if affine is not None:                                                  # scaled env: (obs - shift) / scale
            shift, scale = (np.asarray(v, np.float64).reshape(1, -1) for v in affine)   # in float64, as Agent.predict
            x = g.op("Cast", [g.op("Div", [g.op("Sub", [g.op("Cast", [x], to=T.DOUBLE), g.const(shift, "obs_shift")]),
                                           g.const(scale, "obs_scale")])], to=T.FLOAT)
        if mem_name == "hergd":                                                 # HERGD: [observation, goal, known]
            extra = np.concatenate([np.asarray(memory.goal, np.float32), [np.float32(memory.known)]]).reshape(1, -1)
            batch = g.op("Slice", [g.op("Shape", [x]), g.const(np.array([0], np.int64)), g.const(np.array([1], np.int64))])
            tiled = g.op("Expand", [g.const(extra.astype(np.float32)),
                                    g.op("Concat", [batch, g.const(np.array([extra.shape[1]], np.int64))], axis=0)])
            x = g.op("Concat", [x, tiled], axis=1)
    network, is_actor = _policy_network(agent._trainer.method)
    layers = _linear_layers(network)
    for i, (w, b) in enumerate(layers):                                         # h_{l+1} = relu(h_l W^T + b)
        x = g.op("Gemm", [x, g.const(w, "W"), g.const(b, "b")], transB=1)
        if i < len(layers) - 1:
            x = g.op("Relu", [x])
    act_space = agent.action_space
    if is_actor:
        a = g.op("Tanh", [x])                                                   # mu(x) in [-1, 1]^d
        if isinstance(act_space, spaces.Discrete):                              # section k of [-1, 1] -> action k
            n = int(act_space.n)
            v = g.op("Cast", [g.op("Squeeze", [g.op("Slice", [a, g.const(np.array([0], np.int64)),
                                                               g.const(np.array([1], np.int64)),
                                                               g.const(np.array([1], np.int64))]),
                                               g.const(np.array([1], np.int64))])], to=T.DOUBLE)
            k = g.op("Floor", [g.op("Mul", [g.op("Add", [v, g.const(np.array(1.0))]), g.const(np.array(0.5 * n))])])
            k = g.op("Clip", [k, g.const(np.array(0.0)), g.const(np.array(float(n - 1)))])
            out = g.op("Add", [g.op("Cast", [k], to=T.INT64), g.const(np.array(int(act_space.start), np.int64))], "action")
            out_vi = h.make_tensor_value_info(out, T.INT64, ["N"])
        else:                                                                   # [-1, 1]^d -> [low, high]
            low, high = np.asarray(act_space.low, np.float64).ravel(), np.asarray(act_space.high, np.float64).ravel()
            y = g.op("Add", [g.const((high + low) / 2), g.op("Mul", [g.const((high - low) / 2), g.op("Cast", [a], to=T.DOUBLE)])])
            y = g.op("Reshape", [g.op("Cast", [y], to=T.FLOAT), g.const(np.array([-1, *act_space.shape], np.int64))], "action")
            out, out_vi = y, h.make_tensor_value_info(y, T.FLOAT, ["N", *act_space.shape])
    else:
        idx = g.op("ArgMax", [x], axis=1, keepdims=0)                           # argmax_a Q(x, a)
        if isinstance(act_space, spaces.Discrete):
            out = g.op("Add", [idx, g.const(np.array(int(act_space.start), np.int64))], "action")
            out_vi = h.make_tensor_value_info(out, T.INT64, ["N"])
        else:                                                                   # 21 values from low to high
            from selflearn.rl.build import N_TORQUES as n
            lo, hi = float(np.ravel(act_space.low)[0]), float(np.ravel(act_space.high)[0])
            table = np.linspace(lo, hi, n, dtype=np.float32).reshape(n, *act_space.shape)
            out = g.op("Gather", [g.const(table, "torques"), idx], "action", axis=0)
            out_vi = h.make_tensor_value_info(out, T.FLOAT, ["N", *act_space.shape])
    graph = h.make_graph(g.nodes, "selflearn_greedy_policy", inputs, [out_vi], initializer=g.inits)
    model = h.make_model(graph, opset_imports=[h.make_opsetid("", OPSET)], producer_name="selflearn")
    model.ir_version = min(model.ir_version, 8)
    c = agent.config
    for key, value in {"env": c.env, "method": c.method, "memory": c.memory, "explore": c.explore}.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, str(value)
    onnx.checker.check_model(model)
    return model


def export_onnx(agent: Any, path: str | Path, overwrite: bool = False, what: str = "ONNX output file") -> Path:
    """Write ``agent``'s greedy policy to ``path`` (atomically); returns the path. ``path`` follows the rule
    of every selflearn output (``core.fileio.claim_output``): an existing file is refused unless
    ``overwrite``, a file of a saved agent's or model's folder (``DIR/weights.safetensors``) always, and a
    path another process is writing too; a symbolic link is written through."""
    from selflearn.core.fileio import ONNX_FILE, atomic_write_bytes, claim_output

    _check_agent(agent, "export_onnx")
    fix = "; choose another path, or pass overwrite=True (--overwrite) to replace it"
    with claim_output(path, what, ONNX_FILE, want="file", overwrite=overwrite, fix=fix) as path:
        model = build_graph(agent)
        return atomic_write_bytes(path, model.SerializeToString())


def onnx_inputs(agent: Any, obs_batch: list[Any]) -> dict[str, np.ndarray]:
    """The ONNX graph's input arrays for a list of env observations (at least one, each an observation of
    the agent's observation space, checked as ``Agent.predict`` checks it: one graph input row each)."""
    _check_agent(agent, "onnx_inputs")
    obs_batch = _check_observation_list(obs_batch, "onnx_inputs' observations")
    space = agent.observation_space
    in_space = observation_checker(space)   # shape, dtype and values: a float 2.7 for a Discrete state, NaN, ...
    for i, o in enumerate(obs_batch):
        in_space(o, f"observation {i}")

    def rows(values: list[Any], s: spaces.Space) -> np.ndarray:
        return np.stack([np.asarray(v, np.int64 if isinstance(s, spaces.Discrete) else np.float32) for v in values])

    if isinstance(space, spaces.Dict):
        return {k: rows([o[k] for o in obs_batch], space[k]) for k in ("observation", "desired_goal")}
    return {"observation": rows(obs_batch, space)}


def session(path: str | Path, threads: int = 1):
    """An onnxruntime session on ``threads`` cores (1: the embedded case) of the ONNX model at ``path``."""
    threads = check_whole(threads, "threads")
    if not isinstance(path, (str, Path)):
        raise UserError(f"session needs the path of an ONNX model file, got {type(path).__name__}")
    path = check_input(path, "ONNX model file", "write one with export_onnx or 'selflearn export'")
    try:
        import onnxruntime as ort
        from onnxruntime.capi import onnxruntime_pybind11_state as ort_state
    except ImportError:
        raise UserError("running the ONNX policy needs onnxruntime: pip install 'selflearn[export]'") from None
    ort_errors = tuple(v for v in vars(ort_state).values() if isinstance(v, type) and issubclass(v, Exception))
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = threads
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    try:
        return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
    except ort_errors as exc:
        reason = str(exc).rsplit("failed:", 1)[-1].strip() or type(exc).__name__
        raise UserError(f"{str(path)!r} is not an ONNX model onnxruntime can load ({reason}); "
                        f"write one with export_onnx or 'selflearn export'") from None


def measure_latency(path: str | Path, agent: Any, observations: list[Any], repeats: int = 1000) -> dict[str, float]:
    """Seconds per action with onnxruntime on one core: one observation per call, ``repeats`` calls
    (at least one, over a list of at least one observation)."""
    _check_agent(agent, "measure_latency")
    repeats = check_whole(repeats, "repeats")
    observations = _check_observation_list(observations, "measure_latency's observations")
    sess = session(path, threads=1)
    feeds = [onnx_inputs(agent, [o]) for o in observations]
    for f in feeds[:20]:  # warm-up
        sess.run(None, f)
    times = []
    for i in range(repeats):
        f = feeds[i % len(feeds)]
        t = time.perf_counter()
        sess.run(None, f)
        times.append(time.perf_counter() - t)
    t = np.asarray(times)
    return {"median_s": float(np.median(t)), "mean_s": float(t.mean()), "p99_s": float(np.quantile(t, 0.99)),
            "calls": repeats}


def random_observations(agent: Any, n: int, seed: int = 0) -> list[Any]:
    """``n`` >= 1 observations drawn from the agent's observation space (finite bounds clipped to
    [-10, 10]), from seed ``seed`` >= 0."""
    _check_agent(agent, "random_observations")
    n = check_whole(n, "the number of observations n")
    seed = check_whole(seed, "seed", minimum=0)
    space = agent.observation_space
    rng = np.random.default_rng(seed)

    def draw(s: spaces.Space) -> Any:
        if isinstance(s, spaces.Box):
            low = np.where(np.isfinite(s.low), s.low, -10.0)
            high = np.where(np.isfinite(s.high), s.high, 10.0)
            return rng.uniform(np.maximum(low, -10.0), np.minimum(high, 10.0)).astype(s.dtype)
        if isinstance(s, spaces.MultiBinary):
            return rng.integers(0, 2, size=s.shape).astype(s.dtype)
        if isinstance(s, spaces.Discrete):
            return np.int64(s.start + rng.integers(0, s.n))
        if isinstance(s, spaces.Dict):
            return {k: draw(v) for k, v in s.spaces.items()}
        raise UserError(f"cannot draw observations of {s}; export supports {SUPPORTED}")

    return [draw(space) for _ in range(n)]


__all__ = ["build_graph", "export_onnx", "measure_latency", "onnx_inputs", "random_observations", "session"]

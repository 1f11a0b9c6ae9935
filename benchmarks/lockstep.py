"""Lockstep training against sequential single-agent runs: aggregate agent env-steps per second.

For each combination (DQN+EXPR, DDQN+EXPR, DDQN+PPROP, DDQN+HER on bit-flip, DDPG+EXPR on the paper
pendulum), K agents that differ only in their seed train (a) one after another with ``trainer.train``
and (b) together in one lockstep group (``selflearn.rl.lockstep.group.train_group``), for K = 1, 4, 8, 16.
Same configs, same budgets, same process, one torch thread; the sequential time for K is the sum of the
first K single runs' times, measured interleaved with the lockstep runs so both see the same load.
Aggregate agent env-steps per second = (sum of the agents' env steps) / wall seconds, greedy tests
included. Printed: one row per (combination, K) and the ratio lockstep / sequential; with ``--repeats R``
the whole interleaved sequence runs R times and each row gives the median over the repeats (and the
range of the ratio), which on a shared, loaded machine is steadier than one run. The last column is the
same ratio in CPU seconds of this process (``time.thread_time``), which waiting for a core under load
does not inflate.

    python benchmarks/lockstep.py                 # default budgets (~5 min on 2 idle cores)
    python benchmarks/lockstep.py --episodes 2 --repeats 3
    python benchmarks/lockstep.py --ks 8 --repeats 3 --budget
    python benchmarks/lockstep.py --ks 8 --episodes 8 --repeats 2 --budget --native-update

``--budget`` adds three columns, each a fraction of the 4x target's budget (the K sequential runs' CPU
seconds / 4): the CPU seconds the group spent in its batched updates (``UpdateClock`` around the stacked
method's ``update``, in the timed run), and of those, in its matmuls (``torch.bmm``/``baddbmm``,
``mm``/``addmm`` for a group of one; ``MatmulClock``, in one more run of the group, as the mode's own
cost inflates the run); and the floor, the CPU seconds those matmuls' floating-point operations would
take at the core's fp32 peak (``peak_flops``: the faster of torch's kernel and numpy's BLAS, measured
first). At 1.0 the updates alone would use
the whole budget, with nothing left for the env steps, exploration, sampling, acting and tests. The last
column, 4 / floor, is the ratio lockstep could reach if everything but its matmuls cost nothing and they
ran at the peak: the arithmetic's own ceiling on this machine, for the paper's network and batch.

``--numpy-matmuls`` runs each group once more with its batched matmuls computed by numpy's BLAS (one
thread; ``NumpyMatmuls``) and adds that run's CPU-time ratio: what swapping the kernel would buy. It is a
what-if: the swap changes the last bits of K > 1 updates, so the trainer keeps torch's kernels.

``--native-update`` (the DDQN combinations) runs each group once more with the native update
(``native_update.py``: numpy's BLAS for the 14 matmuls, compiled loops for everything else) beside each of
its updates, on the same batch and state (``NativeShadow``; its |TD| must match the group's), and adds two
columns: those native updates' CPU seconds as a fraction of the 4x budget, and 4 / that fraction, the
ratio lockstep would reach if the group cost nothing but the fastest update built for it. Below 4x, the
target is out of reach of any loop around that update.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # numpy's BLAS on one thread, like torch (before numpy loads)

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.overrides import TorchFunctionMode  # noqa: E402

import bench_args  # noqa: E402

import selflearn.rl.lockstep.nets as lockstep_nets  # noqa: E402
from selflearn.rl.config import RunConfig  # noqa: E402
from selflearn.rl.lockstep.group import train_group  # noqa: E402
from selflearn.rl.lockstep.nets import StackedDDPG, StackedQ  # noqa: E402
from selflearn.rl.trainer import train  # noqa: E402

COMBOS = {
    "DQN+EXPR bit-flip": dict(env="bitflip", method="dqn", memory="expr", explore="eg"),
    "DDQN+EXPR bit-flip": dict(env="bitflip", method="ddqn", memory="expr", explore="eg"),
    "DDPG+EXPR pendulum": dict(env="pendulum", method="ddpg", memory="expr", explore="egc"),
    "DDQN+PPROP bit-flip": dict(env="bitflip", method="ddqn", memory="pprop", explore="eg"),
    "DDQN+HER bit-flip": dict(env="bitflip", method="ddqn", memory="her", explore="eg"),
    # a Gymnasium env (stepped one by one in the group) at the shape of an auto race's arm (selflearn auto)
    "DDQN+EXPR CartPole-v1": dict(env="CartPole-v1", method="ddqn", memory="expr", explore="eg"),
    "DDQN+PPROP CartPole-v1": dict(env="CartPole-v1", method="ddqn", memory="pprop", explore="eg"),
}
DEFAULT_COMBOS = [name for name in COMBOS if "CartPole" not in name]   # the tables of docs/benchmarks.md
CARTPOLE_STEPS = 1000         # CartPole-v1: env steps per --episodes (its episodes run 10-500 steps)


def configs(combo: dict, k: int, episodes: int, n_bits: int) -> list[RunConfig]:
    common = dict(batch_size=64, hidden=(64, 64), learning_starts=200, episodes=episodes, eval_every=1,
                  eval_episodes=1)
    if combo["env"] == "bitflip":
        common.update(n_bits=n_bits, max_episode_steps=200, reward="shaped")
    elif combo["env"] == "CartPole-v1":   # as an auto race's arm: a step budget, one 10-episode test at the end
        common.update(episodes=None, steps=CARTPOLE_STEPS * episodes, eval_every=0, eval_episodes=10)
    else:
        common.update(max_episode_steps=300, eval_episodes=2)
    return [RunConfig(**combo, **common, seed=s) for s in range(k)]


class MatmulClock(TorchFunctionMode):
    """While active: the CPU seconds (``time.thread_time``), the number of calls and the floating-point
    operations (2 m k n per product, the bias add not counted) of the stacked networks' matmuls. Every
    other torch call passes through untimed (the mode's own cost inflates the run's total, so the total
    comes from a run without it)."""

    MATMULS = (torch.bmm, torch.baddbmm, torch.mm, torch.addmm)
    WITH_BIAS = (torch.baddbmm, torch.addmm)      # (bias, a, b): the product is of args 1 and 2

    def __init__(self):
        super().__init__()
        self.seconds, self.calls, self.flops = 0.0, 0, 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func not in self.MATMULS:
            return func(*args, **(kwargs or {}))
        t0 = time.thread_time()
        out = func(*args, **(kwargs or {}))
        self.seconds += time.thread_time() - t0
        self.calls += 1
        a, b = args[1:3] if func in self.WITH_BIAS else args[:2]
        self.flops += 2 * a.numel() * b.shape[-1]   # (.., m, k) @ (.., k, n): 2 m k n per agent
        return out


class _TorchWithNumpyBmm:
    """``torch`` as the stacked networks see it, but ``bmm``/``baddbmm`` computed by numpy's BLAS."""

    def __getattr__(self, name):
        return getattr(torch, name)

    @staticmethod
    def bmm(a, b):
        return torch.from_numpy(np.matmul(a.numpy(), b.numpy()))

    @staticmethod
    def baddbmm(bias, a, b):
        out = np.matmul(a.numpy(), b.numpy())
        out += bias.numpy()
        return torch.from_numpy(out)


class NumpyMatmuls:
    """While active: a lockstep group's batched matmuls (``bmm``/``baddbmm`` in ``lockstep_nets``) run with
    numpy's BLAS on one thread instead of torch's kernel. A what-if for ``--numpy-matmuls``: it changes the
    last bits of K > 1 updates, so the trainer does not do it."""

    def __enter__(self):
        self._torch = lockstep_nets.torch
        lockstep_nets.torch = _TorchWithNumpyBmm()
        return self

    def __exit__(self, *exc) -> None:
        lockstep_nets.torch = self._torch


_PEAK = """
import sys, time
kernel, seconds, sizes = sys.argv[1], float(sys.argv[2]), [int(n) for n in sys.argv[3].split(",")]
if kernel == "torch":
    import torch
    torch.set_num_threads(1)
    square, matmul = (lambda n: torch.rand(n, n)), (lambda a, b, c: torch.mm(a, b, out=c))
else:
    import numpy as np
    square, matmul = (lambda n: np.random.rand(n, n).astype(np.float32)), (lambda a, b, c: np.matmul(a, b, out=c))
best = 0.0
for n in sizes:
    a, b, c = square(n), square(n), square(n)
    matmul(a, b, c)
    reps, t0 = 0, time.process_time()
    while reps < 3 or time.process_time() - t0 < seconds:
        matmul(a, b, c)
        reps += 1
    best = max(best, 2 * n ** 3 * reps / (time.process_time() - t0))
print(best)
"""

#: the fp32 kernels whose peak is measured: torch's (the networks' products) and numpy's BLAS (another
#: kernel on this machine, which may use wider vector units for this CPU than torch's)
PEAK_KERNELS = {"torch": "torch.mm", "numpy": "numpy's BLAS"}


def peak_flops(kernel: str, sizes=(512, 1024, 2048), seconds: float = 0.5) -> float:
    """A kernel's fp32 matmul throughput, FLOP per CPU second: the best of large square products, in a fresh
    process held to one thread (every BLAS thread count at 1), where the kernel is at its most efficient."""
    import os
    import subprocess
    import sys

    env = {**os.environ, **{v: "1" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}}
    out = subprocess.run([sys.executable, "-c", _PEAK, kernel, str(seconds), ",".join(map(str, sizes))], env=env,
                         capture_output=True, text=True, check=True, timeout=300)
    return float(out.stdout.strip())


class UpdateClock:
    """While active: the CPU seconds (``time.thread_time``) and the number of calls spent in the stacked
    methods' ``update`` (one batched update of every agent of a group). Two clock reads per update, so the
    run it clocks is the timed run itself."""

    def __enter__(self):
        self.seconds, self.calls = 0.0, 0
        self._saved = {cls: cls.update for cls in (StackedQ, StackedDDPG)}
        for cls, update in self._saved.items():
            def timed(method, *args, _update=update, **kwargs):
                t0 = time.thread_time()
                try:
                    return _update(method, *args, **kwargs)
                finally:
                    self.seconds += time.thread_time() - t0
                    self.calls += 1
            cls.update = timed
        return self

    def __exit__(self, *exc) -> None:
        for cls, update in self._saved.items():
            cls.update = update


class NativeShadow:
    """While active: before each batched update of a DDQN group, the native update
    (``native_update.ddqn_group_update``: numpy's BLAS for the matmuls, compiled loops for the rest) runs on
    copies of the group's weights, target, Adam state and step, with the same batch; its CPU seconds (the
    call alone, not the copies) are summed. The group then takes its own update, whose |TD| the native one
    must match to float rounding (``off`` counts the entries that differ by more than 1e-4 of 1 + |TD|: a
    near-tie in the argmax may flip), so the figure is the fastest update built for this arithmetic, on the
    run's own batches. A what-if for ``--native-update``: the trainer keeps torch's kernels (the rounding
    differs)."""

    def __enter__(self):
        from native_update import GroupCopy

        self.seconds, self.calls, self.off, self.entries, self._compiled = 0.0, 0, 0, 0, set()
        self._own = own = StackedQ.update

        def shadowed(group, *batch):
            signature = tuple((x.dtype, x.ndim, x.flags.c_contiguous) for x in batch)
            if signature not in self._compiled:    # numba compiles per signature: not the update's cost
                GroupCopy(group).update(*batch)
                self._compiled.add(signature)
            native = GroupCopy(group)
            t0 = time.thread_time()
            td = native.update(*batch)
            self.seconds += time.thread_time() - t0
            self.calls += 1
            own_td = own(group, *batch)
            # agreement to float rounding: a near-tie in DDQN's argmax may flip, so a few entries may differ more
            self.off += int((np.abs(td - own_td) > 1e-4 * (1.0 + np.abs(own_td))).sum())
            self.entries += td.size
            return own_td

        StackedQ.update = shadowed
        return self

    def __exit__(self, *exc) -> None:
        StackedQ.update = self._own


def measure(cfgs: list[RunConfig], ks: list[int], budget: bool = False, numpy_matmuls: bool = False,
            native_update: bool = False) -> dict[int, tuple]:
    """One interleaved pass: single runs of configs[0 .. max K) and a lockstep group of the first K
    configs after the first K single runs. Per K: (sequential steps/s, lockstep steps/s, sequential CPU s,
    lockstep CPU s, with ``budget`` the group's update CPU s and, in one more run, its matmul CPU s and
    FLOPs, with ``numpy_matmuls`` the CPU s of one more run of the group under ``NumpyMatmuls``, and with
    ``native_update`` the CPU s of the native updates in one more run under ``NativeShadow``)."""
    single_s: list[float] = []
    single_cpu: list[float] = []
    single_steps: list[int] = []
    out = {}
    for k in ks:
        while len(single_s) < k:                                   # the sequential runs of the first k configs
            t0, c0 = time.perf_counter(), time.thread_time()
            r = train(cfgs[len(single_s)])
            single_s.append(time.perf_counter() - t0)
            single_cpu.append(time.thread_time() - c0)
            single_steps.append(int(r["env_steps"]))
        with UpdateClock() as updates:
            t0, c0 = time.perf_counter(), time.thread_time()
            group = train_group(cfgs[:k])
            lock_s, lock_cpu = time.perf_counter() - t0, time.thread_time() - c0
        steps = sum(int(r["env_steps"]) for r in group)
        assert steps == sum(single_steps[:k])                      # the same work on both sides
        update_cpu = matmul_cpu = matmul_flops = None
        if budget:
            update_cpu = updates.seconds
            with MatmulClock() as clock:
                train_group(cfgs[:k])
            matmul_cpu, matmul_flops = clock.seconds, clock.flops
        numpy_cpu = None
        if numpy_matmuls:
            with NumpyMatmuls():
                c0 = time.thread_time()
                other = train_group(cfgs[:k])
                numpy_cpu = time.thread_time() - c0
            assert sum(int(r["env_steps"]) for r in other) == steps
        native_cpu = None
        if native_update:
            with NativeShadow() as shadow:
                train_group(cfgs[:k])
            if shadow.calls != updates.calls or shadow.off > 1e-3 * shadow.entries:
                raise SystemExit(f"the native update did not shadow the group's ({shadow.calls} of {updates.calls} "
                                 f"updates; {shadow.off} of {shadow.entries} |TD| entries off by over 1e-4)")
            native_cpu = (shadow.seconds, shadow.off, shadow.entries)
        out[k] = (steps / sum(single_s[:k]), steps / lock_s, sum(single_cpu[:k]), lock_cpu, update_cpu, matmul_cpu,
                  matmul_flops, numpy_cpu, native_cpu)
    return out


def combo_list(text: str) -> list[str]:
    """'DQN+EXPR bit-flip,DDQN+HER bit-flip' -> names of COMBOS, at least one."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in COMBOS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown combination {unknown[0]!r}; choose from: " + ", ".join(COMBOS)
                                         if unknown else "give at least one combination: " + ", ".join(COMBOS))
    return names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=bench_args.positive_int, default=3,
                    help="training episodes per agent (200 flips / 300 steps; CartPole-v1: "
                         f"{CARTPOLE_STEPS} env steps each)")
    ap.add_argument("--n-bits", type=bench_args.positive_int, default=10)
    ap.add_argument("--ks", type=bench_args.positive_int_list, default=[1, 4, 8, 16],
                    help="group sizes, comma-separated (default 1,4,8,16)")
    ap.add_argument("--repeats", type=bench_args.positive_int, default=1,
                    help="interleaved passes per combination (median reported)")
    ap.add_argument("--combos", type=combo_list, default=DEFAULT_COMBOS,
                    help="comma-separated names from: " + ", ".join(COMBOS))
    ap.add_argument("--budget", action="store_true",
                    help="add the group's update and matmul CPU time as fractions of the 4x budget (module docstring)")
    ap.add_argument("--numpy-matmuls", action="store_true",
                    help="add the CPU-time ratio of the group with its batched matmuls run by numpy's BLAS (a what-if)")
    ap.add_argument("--native-update", action="store_true",
                    help="add, for the DDQN combinations, the native update's CPU time on the group's own batches "
                         "as a fraction of the 4x budget, and the ratio if it were all the group cost (a what-if)")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ks = sorted(set(a.ks))
    print(f"# lockstep benchmark, {platform.machine()}, torch {torch.__version__}, one thread, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; episodes={a.episodes}, n_bits={a.n_bits}, "
          f"repeats={a.repeats}")
    peak = None
    if a.budget:
        peaks = {name: peak_flops(kernel) for kernel, name in PEAK_KERNELS.items()}
        peak = max(peaks.values())     # the floor is taken at the faster of the two kernels
        print("# fp32 matmul peak, one thread, best of 512/1024/2048 squares, GFLOP per CPU second: "
              + ", ".join(f"{k} {v / 1e9:.0f}" for k, v in peaks.items()) + "; the floor uses the higher")
    share_head = (" group's updates / 4x budget | their matmuls / 4x budget | their FLOPs at the peak / 4x budget"
                  " | ratio ceiling |") if a.budget else ""
    what_if_head = (" CPU-time ratio, numpy's matmuls |" if a.numpy_matmuls else "") + \
        (" native updates / 4x budget | ratio, native updates only |" if a.native_update else "")
    print("| combination | K | sequential agent-steps/s | lockstep agent-steps/s | ratio (range) | CPU-time ratio |"
          + share_head + what_if_head)
    print("|---|---|---|---|---|---|" + ("---|---|---|---|" if a.budget else "") + ("---|" if a.numpy_matmuls else "")
          + ("---|---|" if a.native_update else ""))
    rows, checks = [], []
    for name in a.combos:
        cfgs = configs(COMBOS[name], max(ks), a.episodes, a.n_bits)
        train(cfgs[0].replace(episodes=1, steps=None))              # warm-up (numba, torch)
        native = a.native_update and COMBOS[name]["method"] == "ddqn"     # the native update is DDQN's
        passes = [measure(cfgs, ks, a.budget, a.numpy_matmuls, native) for _ in range(a.repeats)]
        for k in ks:
            seq = statistics.median(p[k][0] for p in passes)
            lock = statistics.median(p[k][1] for p in passes)
            ratios = [p[k][1] / p[k][0] for p in passes]
            cpu = statistics.median(p[k][2] / p[k][3] for p in passes)
            ratio = statistics.median(ratios)
            rows.append(dict(combination=name, k=k, sequential=seq, lockstep=lock, ratio=ratio, ratios=ratios,
                             cpu_ratio=cpu))
            spread = f" ({min(ratios):.2f}-{max(ratios):.2f})" if len(ratios) > 1 else ""
            share = ""
            if a.budget:   # CPU s / (sequential CPU s / 4), per pass
                for column, key in ((4, "updates_share_of_4x_budget"), (5, "matmuls_share_of_4x_budget")):
                    shares = [p[k][column] / (p[k][2] / 4) for p in passes]
                    rows[-1][key] = shares
                    share += f" {statistics.median(shares):.2f}" + (f" ({min(shares):.2f}-{max(shares):.2f})"
                                                                   if len(shares) > 1 else "") + " |"
                # the floor: the group's matmul FLOPs at the core's peak, against the budget; and the ratio
                # lockstep would reach if every other part of its run cost nothing and its matmuls ran at peak
                floor = statistics.median(p[k][6] / peak / (p[k][2] / 4) for p in passes)
                rows[-1].update(matmul_flops=passes[0][k][6], peak_flops_per_s=peak, floor_share_of_4x_budget=floor,
                                ratio_ceiling=4 / floor)
                share += f" {floor:.2f} | {4 / floor:.1f}x |"
            if a.numpy_matmuls:
                numpy_ratio = statistics.median(p[k][2] / p[k][7] for p in passes)
                rows[-1]["cpu_ratio_numpy_matmuls"] = numpy_ratio
                share += f" {numpy_ratio:.2f}x |"
            if native:     # the native updates alone against the budget; and the ratio if they were the whole group
                shares = [p[k][8][0] / (p[k][2] / 4) for p in passes]
                rows[-1].update(native_updates_share_of_4x_budget=shares,
                                ratio_native_updates_only=4 / statistics.median(shares),
                                native_td_entries_off=sum(p[k][8][1] for p in passes),
                                native_td_entries=sum(p[k][8][2] for p in passes))
                share += (f" {statistics.median(shares):.2f}" + (f" ({min(shares):.2f}-{max(shares):.2f})"
                                                                if len(shares) > 1 else "")
                          + f" | {4 / statistics.median(shares):.1f}x |")
            elif a.native_update:
                share += " n/a (DDQN only) | n/a |"
            print(f"| {name} | {k} | {seq:.0f} | {lock:.0f} | {ratio:.2f}x{spread} | {cpu:.2f}x |{share}", flush=True)
            if native:
                checks.append(f"# {name}, K = {k}: the native |TD| differed from the group's by over 1e-4 of "
                              f"1 + |TD| in {rows[-1]['native_td_entries_off']} of {rows[-1]['native_td_entries']} "
                              "entries")
    for line in checks:
        print(line)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    bench_args.run(main)

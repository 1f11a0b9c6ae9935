"""Where a lockstep group's update time goes, and whether a compiled update would buy the 4x target.

    python benchmarks/lockstep_update.py [--k 8] [--rounds 4] [--no-compile] [--cpp-wrapper] [--native] [--json FILE]

DDQN on bit-flip (n = 10, the shapes of ``benchmarks/lockstep.py``: hidden [64, 64], batch 64), on random
batches, one torch thread, CPU time (``time.thread_time``), best of 6 passes over 50 batches per figure:

* one agent's update (``DDQN.update``, the single-agent trainer's) and the group's (``StackedQ.update``,
  the lockstep trainer's, K agents), so the update's own lockstep ratio K x single / group;
* the group's matmuls alone: each of the update's 14 matmul shapes timed as ``baddbmm``/``bmm`` over K and
  as ``addmm``/``mm`` for one agent, and one large (1024 x 1024) matmul for the core's fp32 rate; and the
  same K-stacked products with numpy's BLAS (``np.matmul``, one BLAS thread), another kernel the group's
  matmuls could use (the two kernels alternate shape by shape over 3 rounds; medians);
* the same update written as one pure function of the stacked buffers, run eagerly and under
  ``torch.compile`` (inductor; it needs a C++ compiler, and is skipped with a line saying why when there is
  none), in rounds interleaved with the code's update; the compiled function's |TD| is checked against
  the code's on the same parameters (float tolerance: a compiled kernel may round differently).
  ``--cpp-wrapper`` compiles with inductor's C++ wrapper, which calls the compiled kernels from C++ with no
  Python between them (if the update were bound by per-call overhead, this is where it would show).
* ``--native``: the same update as one numba function (``benchmarks/native_update.py``: numpy's BLAS for
  the matmuls, compiled loops for the rest, Adam and the target update included), for the group and for
  one agent, in the same rounds; checked first against the code's group update over 20 batches (|TD| and
  parameters to float tolerance); and its Adam step timed alone, with and without numba's default
  zero-division checks, beside torch's fused Adam.

Nothing here changes the trainer: it measures whether compiling the update (which would change the last
bits of K > 1 updates, so the published grid would have to run again) is worth it.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # numpy's BLAS on one thread, like torch (before numpy loads)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import bench_args  # noqa: E402
from selflearn.rl.build import build  # noqa: E402
from selflearn.rl.config import RunConfig  # noqa: E402
from selflearn.rl.lockstep.nets import stack_methods  # noqa: E402
from selflearn.rl.memory.base import Batch  # noqa: E402

N_BITS, BATCH, HIDDEN = 10, 64, (64, 64)


def best_us(fn, batches, passes: int = 6) -> float:
    best = float("inf")
    for _ in range(passes):
        t = time.thread_time()
        for b in batches:
            fn(*b)
        best = min(best, (time.thread_time() - t) / len(batches))
    return best * 1e6


def call_us(fn, calls: int = 2000) -> float:
    for _ in range(50):
        fn()
    t = time.thread_time()
    for _ in range(calls):
        fn()
    return (time.thread_time() - t) / calls * 1e6


def functional_update(layout, k: int, gamma: float, batch: int):
    """The DDQN update of ``StackedQ.update`` as one pure function (flat buffers in, flat gradient and |TD|
    out), for ``torch.compile``: y = r + gamma (1-d) Q'(s', argmax_a Q(s', a)); dL/dQ = 2 w delta / B."""
    last = len(layout) - 1

    def forward(flat, x, keep):
        for i, (w_off, b_off, n_out, n_in) in enumerate(layout):
            keep.append(x)
            x = torch.baddbmm(flat[:, b_off:b_off + n_out].unsqueeze(1), x,
                              flat[:, w_off:w_off + n_out * n_in].view(k, n_in, n_out))
            if i < last:
                x = torch.relu(x)
        return x

    def update(flat, target_flat, obs, action, reward, next_obs, done, weights):
        a_star = forward(flat, next_obs, []).argmax(dim=2, keepdim=True)
        y = reward + gamma * (1.0 - done) * forward(target_flat, next_obs, []).gather(2, a_star).squeeze(2)
        keep: list[torch.Tensor] = []
        q_all = forward(flat, obs, keep)
        td = q_all.gather(2, action).squeeze(2) - y
        d = torch.zeros_like(q_all).scatter(2, action, (weights * td * (2.0 / batch)).unsqueeze(2))
        pieces = []
        for i in range(last, -1, -1):
            w_off, b_off, n_out, n_in = layout[i]
            h = keep[i]
            pieces += [(w_off, torch.bmm(h.transpose(1, 2), d).reshape(k, -1)), (b_off, d.sum(1))]
            if i > 0:
                w = flat[:, w_off:w_off + n_out * n_in].view(k, n_in, n_out).transpose(1, 2)
                d = torch.bmm(d, w) * (h > 0)
        return torch.cat([p for _, p in sorted(pieces, key=lambda p: p[0])], 1), td.abs()

    return update


def as_tensors(arrays):
    """A batch's arrays (obs, action, reward, next_obs, done, weights) as the update function's tensors."""
    obs, action, *rest = (torch.from_numpy(x) for x in arrays)
    return (obs, action.unsqueeze(2), *rest)


def native_updates(group, batches):
    """The numba update (``native_update.ddqn_group_update``) on copies of the group's state: for the K
    agents and for the first agent alone, as ``fn(*arrays)``; and how closely it follows the code's group
    update over the first 20 batches (run here on a copy of the group, which the timing then reuses)."""
    import copy

    from native_update import GroupCopy

    check, ref = GroupCopy(group), copy.deepcopy(group)
    worst_td = worst_p = 0.0
    for b in batches[:20]:
        td_ref = ref.update(*b)
        td = check.update(*b)
        worst_td = max(worst_td, float(np.abs(td - td_ref).max()))
        worst_p = max(worst_p, float(np.abs(check.flat - ref.q.flat.numpy()).max()))
    if worst_td > 1e-4 or worst_p > 1e-4:
        raise SystemExit(f"the native update does not follow the code's (|TD| {worst_td:.1e}, parameters {worst_p:.1e})")
    return (GroupCopy(group).update, GroupCopy(group, slice(0, 1)).update,
            dict(max_abs_td=worst_td, max_abs_param=worst_p))


def adam_timings(group) -> dict[str, float]:
    """CPU us of one Adam step plus the soft target update on copies of the group's (K, P) buffers: the
    native loop, the same loop under numba's default error model (a zero check on every division), and
    torch's fused Adam kernel with ``lerp_`` (what the code's group update runs)."""
    from native_update import adam_and_target, adam_and_target_checked

    o = group.optimizer
    flat, target, grad, m, v = (x.numpy().copy() for x in (group.q.flat, group.q_target.flat, group.q.flat,
                                                             o.m, o.v))
    scalars = [np.float32(x) for x in (o.lr, o.betas[0], o.betas[1], o.eps, group.tau)]
    step = [1]

    def native(fn):
        def call():
            step[0] += 1
            fn(flat, target, grad, m, v, step[0], *scalars)
        return call

    tf, tt, tg, tm, tv = (torch.from_numpy(x.copy()) for x in (flat, target, grad, m, v))
    t_step = torch.zeros(())

    def fused():
        t_step.add_(1)
        torch._fused_adam_([tf], [tg], [tm], [tv], [], [t_step], lr=o.lr, beta1=o.betas[0], beta2=o.betas[1],
                           weight_decay=0.0, eps=o.eps, amsgrad=False, maximize=False)
        tt.lerp_(tf, group.tau)

    return {"numba": call_us(native(adam_and_target)), "numba_checked": call_us(native(adam_and_target_checked)),
            "torch_fused": call_us(fused)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--k", type=bench_args.positive_int, default=8, help="agents in the group (default 8)")
    ap.add_argument("--rounds", type=bench_args.positive_int, default=4, help="interleaved rounds (default 4)")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile rows")
    ap.add_argument("--cpp-wrapper", action="store_true",
                    help="compile with inductor's C++ wrapper (no Python between the compiled kernels)")
    ap.add_argument("--native", action="store_true",
                    help="also time the update as one numba function (benchmarks/native_update.py), group and one agent")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    k = a.k
    configs = [RunConfig(env="bitflip", method="ddqn", memory="expr", explore="eg", n_bits=N_BITS, seed=s,
                         batch_size=BATCH, hidden=HIDDEN, reward="shaped") for s in range(k)]
    methods = [build(c).method for c in configs]
    group = stack_methods(methods)
    single = build(configs[0]).method
    rng = np.random.default_rng(0)
    obs_dim = group.q.layout[0][3]

    def batch():
        return (rng.integers(0, 2, (k, BATCH, obs_dim)).astype(np.float32),
                rng.integers(0, group.n_actions, (k, BATCH)).astype(np.int64),
                rng.random((k, BATCH), dtype=np.float32), rng.integers(0, 2, (k, BATCH, obs_dim)).astype(np.float32),
                (rng.random((k, BATCH)) < 0.1).astype(np.float32), np.ones((k, BATCH), np.float32))

    batches = [batch() for _ in range(50)]
    singles = [(Batch(*[x[0] for x in b], indices=np.arange(BATCH)),) for b in batches]
    out: dict = {"k": k, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}

    # the matmuls of one update: 3 forwards (online s', target s', online s) + dL/dW per layer + dL/dx below the top
    layers = [(n_in, n_out) for _, _, n_out, n_in in group.q.layout]
    shapes = [(BATCH, n_in, n_out) for n_in, n_out in layers] * 3
    shapes += [(n_in, BATCH, n_out) for n_in, n_out in layers] + [(BATCH, n_out, n_in) for n_in, n_out in layers[1:]]
    flops = sum(2 * m * kk * n for m, kk, n in shapes)
    # each product shape with torch (``bmm`` over K) and with numpy's BLAS on the same K-stacked arrays
    # (``np.matmul``, one BLAS thread: another kernel the group's matmuls could use), the two kernels
    # alternating shape by shape for 3 rounds (the median of each), so that a drift of the VM's clock
    # falls on both alike
    def torch_call(m, kk, n):
        x, w = torch.randn(k, m, kk), torch.randn(k, kk, n)
        return lambda: torch.bmm(x, w)

    def numpy_call(m, kk, n):
        x, w = np.random.rand(k, m, kk).astype(np.float32), np.random.rand(k, kk, n).astype(np.float32)
        o = np.empty((k, m, n), np.float32)
        return lambda: np.matmul(x, w, out=o)

    calls = [(torch_call(*shape), numpy_call(*shape)) for shape in shapes]
    rounds = [[(call_us(t, 500), call_us(u, 500)) for t, u in calls] for _ in range(3)]
    per_shape_torch = [float(np.median([r[i][0] for r in rounds])) for i in range(len(shapes))]
    per_shape_numpy = [float(np.median([r[i][1] for r in rounds])) for i in range(len(shapes))]
    mm_k = sum(per_shape_torch)
    mm_1 = sum(call_us(lambda x=torch.randn(m, kk), w=torch.randn(kk, n): torch.mm(x, w), 500) for m, kk, n in shapes)
    big = torch.randn(1024, 1024)
    big_rate = 2 * 1024 ** 3 / (call_us(lambda: torch.mm(big, big), 10) * 1e-6) / 1e9
    mm_np = sum(per_shape_numpy)
    out.update(matmul_flops_per_agent_update=flops, group_matmuls_us=mm_k, single_matmuls_us=mm_1,
               large_matmul_gflops=big_rate, group_matmuls_numpy_us=mm_np,
               per_shape=[dict(m=m, k=kk, n=n, torch_us=t, numpy_us=u)
                          for (m, kk, n), t, u in zip(shapes, per_shape_torch, per_shape_numpy)])
    print(f"K = {k}, DDQN on bit-flip n = {N_BITS}, hidden {list(HIDDEN)}, batch {BATCH}, one thread, CPU us")
    print(f"the update's {len(shapes)} matmuls: one agent {mm_1:.0f} us ({flops / mm_1 / 1e3:.0f} GFLOP/s), the group "
          f"{mm_k:.0f} us ({k * flops / mm_k / 1e3:.0f} GFLOP/s; {k * mm_1 / mm_k:.2f}x over {k} alone); "
          f"a 1024 x 1024 matmul runs at {big_rate:.0f} GFLOP/s")
    print(f"the group's {len(shapes)} matmuls with numpy's BLAS (one thread): {mm_np:.0f} us "
          f"({k * flops / mm_np / 1e3:.0f} GFLOP/s; {mm_k / mm_np:.2f}x torch's); per product shape, K x (m, k) @ (k, n):")
    for (m, kk, n), t, u in zip(shapes, per_shape_torch, per_shape_numpy):
        rate = 2 * k * m * kk * n / 1e3
        print(f"  ({m}, {kk}) @ ({kk}, {n}): torch {t:.1f} us ({rate / t:.0f} GFLOP/s), numpy {u:.1f} us ({rate / u:.0f} GFLOP/s)")

    compiled = None
    if not a.no_compile:
        if a.cpp_wrapper:
            import torch._inductor.config as inductor_config
            inductor_config.cpp_wrapper = True
        out["cpp_wrapper"] = a.cpp_wrapper
        fn = functional_update(group.q.layout, k, group.gamma, BATCH)
        try:
            compiled = torch.compile(fn, dynamic=False)
        except Exception as exc:  # noqa: BLE001
            print(f"torch.compile unavailable: {type(exc).__name__}: {exc}".splitlines()[0])
    q, target, opt = group.q, group.q_target, group.optimizer

    def run(f):
        def step(*arrays):
            g, td = f(q.flat, target.flat, *as_tensors(arrays))
            q.grad.copy_(g)
            opt.step()
            target.flat.lerp_(q.flat, group.tau)
            return td.numpy()
        return step

    eager_fn = functional_update(group.q.layout, k, group.gamma, BATCH)
    if compiled is not None:
        t0 = time.time()
        try:
            with torch.no_grad():
                td_c = compiled(q.flat, target.flat, *as_tensors(batches[0]))[1]
                td_e = eager_fn(q.flat, target.flat, *as_tensors(batches[0]))[1]
            out["compile_seconds"] = time.time() - t0
            out["compiled_max_abs_td_difference"] = float((td_c - td_e).abs().max())
            how = " with the C++ wrapper" if a.cpp_wrapper else ""
            print(f"compiled{how} in {out['compile_seconds']:.1f} s; |TD| agrees with the eager function to "
                  f"{out['compiled_max_abs_td_difference']:.1e}")
        except Exception as exc:  # noqa: BLE001
            print(f"torch.compile failed: {type(exc).__name__}: {exc}".splitlines()[0])
            compiled = None

    native_group = native_single = None
    if a.native:
        native_group, native_single, agreement = native_updates(group, batches)
        out["native_agreement"] = agreement
        print(f"native (numba) update: agrees with the code's group update over 20 batches to |TD| "
              f"{agreement['max_abs_td']:.1e}, parameters {agreement['max_abs_param']:.1e}")
        out["adam_us"] = adam = adam_timings(group)
        print(f"Adam + the soft target update on the group's {tuple(group.q.flat.shape)} buffers: numba "
              f"{adam['numba']:.1f} us, numba with its default zero-division checks {adam['numba_checked']:.1f} us, "
              f"torch's fused Adam + lerp_ {adam['torch_fused']:.1f} us")

    rows = []
    with torch.no_grad():
        for r in range(a.rounds):
            row = {"single_update_us": best_us(single.update, singles),
                   "group_update_us": best_us(group.update, batches),
                   "functional_eager_us": best_us(run(eager_fn), batches)}
            if compiled is not None:
                row["functional_compiled_us"] = best_us(run(compiled), batches)
            if native_group is not None:
                row["native_group_us"] = best_us(native_group, batches)
                row["native_single_us"] = best_us(native_single, [tuple(x[:1] for x in b) for b in batches])
            rows.append(row)
            print(f"round {r}: one agent {row['single_update_us']:.0f} us, the group {row['group_update_us']:.0f} us "
                  f"({k * row['single_update_us'] / row['group_update_us']:.2f}x over {k} alone); the update as one "
                  f"function: eager {row['functional_eager_us']:.0f} us"
                  + (f", compiled {row['functional_compiled_us']:.0f} us "
                     f"({row['functional_compiled_us'] / row['group_update_us']:.2f} of the code's update time)"
                     if compiled is not None else "")
                  + (f"; native: the group {row['native_group_us']:.0f} us, one agent {row['native_single_us']:.0f} us"
                     if native_group is not None else ""))
    out["rounds"] = rows
    med = {key: float(np.median([r[key] for r in rows])) for key in rows[0]}
    out["medians"] = med
    print(f"medians: the group's update {k * med['single_update_us'] / med['group_update_us']:.2f}x over {k} "
          f"alone" + (f"; the compiled update takes {med['functional_compiled_us'] / med['group_update_us']:.2f} "
                      f"of the code's update time"
                      if compiled is not None else ""))
    if native_group is not None:
        print(f"medians, native: the group's update {med['native_group_us']:.0f} us "
              f"({med['native_group_us'] / med['group_update_us']:.2f} of the code's), one agent's "
              f"{med['native_single_us']:.0f} us ({med['native_single_us'] / med['single_update_us']:.2f} of the "
              f"code's); the update's lockstep ratio, native on both sides: "
              f"{k * med['native_single_us'] / med['native_group_us']:.2f}x; the code's single agent against the "
              f"native group: {k * med['single_update_us'] / med['native_group_us']:.2f}x")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()

"""The benchmark scripts refuse malformed arguments and unreadable data with one line and exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _run(script: str, *args: str) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True, text=True,
                          cwd=BENCH, timeout=120)
    return proc.returncode, proc.stderr


@pytest.mark.parametrize("script, args, words", [
    ("pgp_training_seeds.py", ["--out", "x", "--train-seeds", "a,b"], "not a comma-separated list"),
    ("pgp_training_seeds.py", ["--out", "x", "--train-seeds", "1,1"], "distinct seeds"),
    ("pgp_training_seeds.py", ["--out", "x", "--domain", "nope"], "unknown domain 'nope'; choose one of:"),
    ("pgp_training_seeds.py", ["--out", "x", "--eval-episodes", "0"], "0 must be >= 1"),
    ("pgp_train_step.py", ["--steps", "ten"], "'ten' is not a whole number"),
    ("pgp_train_step.py", ["--domain", "lightdrak"], "unknown domain 'lightdrak'"),
    ("grid_rerun.py", ["--store", "s.sqlite", "--groups", "0"], "0 must be >= 1"),
    ("lockstep_update.py", ["--k", "0"], "0 must be >= 1"),
    ("lockstep.py", ["--ks", "4,x"], "not a comma-separated list of whole numbers"),
    ("lockstep.py", ["--ks", "0,8"], "whole numbers >= 1"),
    ("lockstep.py", ["--combos", "DQN+EXPR bit-flip,nope"], "unknown combination 'nope'; choose from:"),
    ("lockstep.py", ["--repeats", "0"], "0 must be >= 1"),
    ("checks_cost.py", ["--rounds", "0"], "0 must be >= 1"),
])
def test_a_malformed_argument_is_one_argparse_line(script, args, words):
    code, err = _run(script, *args)
    assert code == 2 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith(f"{script}: error: argument ") and words in err, err


def test_a_store_that_is_not_one_is_one_line(tmp_path):
    bad = tmp_path / "grid.sqlite"
    bad.write_text("not a database")
    code, err = _run("grid_rerun.py", "--store", str(bad))
    assert code == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and str(bad) in err, err


def test_a_corrupt_data_file_is_one_line(tmp_path):
    bad = tmp_path / "histories.npz"
    bad.write_bytes(b"not a history file")
    code, err = _run("pgp_train_step.py", "--data", str(bad))
    assert code == 2 and "Traceback" not in err, err
    assert err.strip().splitlines() == [err.strip()] and "is not a selflearn history file" in err, err


def test_the_grid_rerun_compares_every_number_but_the_times(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    from grid_rerun import first_difference, strip_times

    stored = {"success_rate": 0.8, "train_seconds": 12.0, "group_wall_seconds": 40.0, "stopped_by_time": False,
              "per_n": [{"n": 1, "episodes_to_solve": [1, 2]}], "steps_per_second": 900.0}
    rerun = dict(stored, train_seconds=7.5, group_wall_seconds=21.0, steps_per_second=1500.0)
    assert first_difference(strip_times(stored), strip_times(rerun)) is None
    rerun["per_n"] = [{"n": 1, "episodes_to_solve": [1, 3]}]
    assert first_difference(strip_times(stored), strip_times(rerun)) == "per_n.[0].episodes_to_solve.[1]: 2 against 3"
    assert "stopped_by_time" in first_difference(strip_times(stored), strip_times(dict(stored, stopped_by_time=True)))


def test_grid_rerun_compares_a_second_store_cell_by_cell(tmp_path):
    from selflearn.partA import presets as P
    from selflearn.runs.store import ResultsStore

    group = P.groups(P.grid_configs("paper-faithful", 3))[0]
    main, rerun = tmp_path / "main.sqlite", tmp_path / "rerun.sqlite"
    for path, wall, rate in ((main, 300.0, 0.5), (rerun, 100.0, 0.5)):
        with ResultsStore(path) as store:
            for i, c in enumerate(group):
                store.put(P.KIND, c, {"success_rate": rate + i, "group_wall_seconds": wall}, None, wall)
    proc = subprocess.run([sys.executable, str(BENCH / "grid_rerun.py"), "--store", str(main), "--compare", str(rerun)],
                          capture_output=True, text=True, cwd=BENCH, timeout=120)
    out = proc.stdout
    assert proc.returncode == 0, proc.stderr
    assert "1 of 117 groups finished" in out and f"{len(group)} of {len(group)} of those cells identical" in out, out
    assert "100 in the rerun, 300 as" in out and "(ratio 0.33)" in out, out
    with ResultsStore(rerun) as store:  # one cell of the rerun differs in a number that is not a time
        store.put(P.KIND, group[0], {"success_rate": 0.25, "group_wall_seconds": 100.0}, None, 100.0)
    code, err = _run("grid_rerun.py", "--store", str(main), "--compare", str(rerun))
    assert code == 1, err


def test_grid_rerun_reruns_a_named_group_repeatedly_in_this_process(tmp_path):
    from selflearn.partA import presets as P
    from selflearn.partA.cells import group_job
    from selflearn.partA.paper_report import group_label
    from selflearn.runs.store import ResultsStore

    group = next(g for g in P.groups(P.grid_configs("paper-faithful", 3))
                 if group_label(g[0]) == "ou-study, OU theta=sigma")
    store_path = tmp_path / "main.sqlite"
    results = group_job({"cells": group})["results"]
    with ResultsStore(store_path) as store:
        for c, r in zip(group, results):
            store.put(P.KIND, c, r, None, 0.01)
    proc = subprocess.run([sys.executable, str(BENCH / "grid_rerun.py"), "--store", str(store_path), "--match",
                           "OU theta=sigma", "--repeat", "2", "--workers", "1"],
                          capture_output=True, text=True, cwd=BENCH, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "1/1 cells identical" in proc.stdout and "1 of 1 groups gave the same cells in all 2 runs (this process)" \
        in proc.stdout, proc.stdout
    code, err = _run("grid_rerun.py", "--store", str(store_path), "--match", "no such group")
    assert code == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "'no such group'" in err and "labels look like" in err, err


def test_the_update_probe_times_the_same_arithmetic_as_the_lockstep_update(monkeypatch):
    """benchmarks/lockstep_update.py times the DDQN update written as one pure function (for torch.compile):
    its gradient and |TD| must be the lockstep trainer's, or the comparison would time something else."""
    import numpy as np
    import torch

    monkeypatch.syspath_prepend(str(BENCH))
    from lockstep_update import BATCH, HIDDEN, as_tensors, functional_update

    from selflearn.rl.build import build
    from selflearn.rl.config import RunConfig
    from selflearn.rl.lockstep.nets import stack_methods

    k = 3
    group = stack_methods([build(RunConfig(env="bitflip", method="ddqn", memory="expr", explore="eg", n_bits=4,
                                           seed=s, batch_size=BATCH, hidden=HIDDEN)).method for s in range(k)])
    rng = np.random.default_rng(1)
    dim = group.q.layout[0][3]
    obs, next_obs = (rng.integers(0, 2, (k, BATCH, dim)).astype(np.float32) for _ in range(2))
    action = rng.integers(0, group.n_actions, (k, BATCH)).astype(np.int64)
    reward, weights = rng.random((k, BATCH), dtype=np.float32), rng.random((k, BATCH), dtype=np.float32)
    done = (rng.random((k, BATCH)) < 0.2).astype(np.float32)
    fn = functional_update(group.q.layout, k, group.gamma, BATCH)
    with torch.no_grad():
        grad, td = fn(group.q.flat.clone(), group.q_target.flat.clone(),
                      *as_tensors((obs, action, reward, next_obs, done, weights)))
    td_code = group.update(obs, action, reward, next_obs, done, weights)    # fills group.q.grad, then steps
    assert float(grad.abs().max()) > 0
    torch.testing.assert_close(grad, group.q.grad, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(td.numpy(), td_code, rtol=1e-5, atol=1e-6)


def test_the_budget_clocks_time_every_update_and_matmul_of_a_lockstep_group_and_nothing_else(monkeypatch):
    """benchmarks/lockstep.py --budget: UpdateClock must see every batched update of a group and put the
    stacked method's own ``update`` back afterwards; MatmulClock must see each of a DDQN group's 14 matmuls
    per update (3 forwards of 3 layers as baddbmm, dL/dW of 3 layers and dL/dx of 2 as bmm). Each clock's
    seconds must be a part of the run, not the whole, and the matmuls a part of the updates."""
    import time

    import torch

    monkeypatch.syspath_prepend(str(BENCH))
    from lockstep import MatmulClock, UpdateClock

    from selflearn.rl.config import RunConfig
    from selflearn.rl.lockstep.group import train_group
    from selflearn.rl.lockstep.nets import StackedQ

    cfgs = [RunConfig(env="bitflip", method="ddqn", memory="expr", explore="eg", n_bits=4, seed=s, episodes=3,
                      batch_size=16, hidden=(16, 16), learning_starts=8, max_episode_steps=20, eval_every=1,
                      eval_episodes=1) for s in range(2)]
    own_update = StackedQ.update
    t0 = time.thread_time()
    with UpdateClock() as update_clock:
        train_group(cfgs)
    update_total = time.thread_time() - t0
    assert StackedQ.update is own_update
    t0 = time.thread_time()
    with MatmulClock() as clock:
        results = train_group(cfgs)
    total = time.thread_time() - t0
    updates = results[0]["updates"]
    assert updates > 0 and all(r["updates"] == updates for r in results)
    assert update_clock.calls == updates
    assert 0.0 < update_clock.seconds < update_total
    assert clock.calls == 14 * updates
    # FLOPs, 2 m k n per product: input 4 (the bits; without hindsight the goal is not an input), layers
    # 4-16-16-4, batch 16, 2 agents; 3 forwards and dL/dW of every layer, dL/dx of the two upper layers
    layer_flops = [2 * 16 * n_in * n_out for n_in, n_out in ((4, 16), (16, 16), (16, 4))]
    assert clock.flops == 2 * updates * (4 * sum(layer_flops) + layer_flops[1] + layer_flops[2])
    assert 0.0 < clock.seconds < total
    assert clock.seconds < update_clock.seconds                # the matmuls are inside the updates
    torch.bmm(torch.ones(1, 2, 2), torch.ones(1, 2, 2))      # outside the mode: not counted
    assert clock.calls == 14 * updates


def _lookup_doc(winners: dict, noise: dict, verdicts: dict) -> dict:
    """A lookup document in the shape ``selflearn report`` writes: cells (action, state, reward) -> winner."""
    table = [dict(action_space=cell[0], state_space=cell[1], reward=cell[2], within_noise=noise.get(cell),
                  winner=None if w is None else dict(method=w[0], memory=w[1], exploration="EG", batch_size=64))
             for cell, w in winners.items()]
    claims = [dict(claim=name, verdict=v, text=f"{v} text") for name, v in verdicts.items()]
    return dict(source="test", table=table, claims=claims)


def test_the_lookup_agreement_gives_each_cell_and_claim_its_verdict(monkeypatch):
    """benchmarks/lookup_agreement.py: same / same method / a tie broken the other way / differs, per cell;
    the same verdict or not, per claim."""
    monkeypatch.syspath_prepend(str(BENCH))
    from lookup_agreement import compare, markdown

    cells = [("discrete", "discrete", r) for r in ("shaped", "non-shaped")] + \
            [("continuous", "continuous", r) for r in ("shaped", "non-shaped")] + [("continuous", "discrete", "shaped")]
    a = _lookup_doc(dict(zip(cells, [("DDQN", "EXPR"), ("DDQN", "HER(EXPR)"), ("DDPG", "EXPR"), ("DDPG", "PPROP"),
                                     None])),
                    {cells[2]: False, cells[3]: False}, {"c1": "supported", "c2": "within noise"})
    b = _lookup_doc(dict(zip(cells, [("DDQN", "EXPR"), ("DDQN", "PPROP"), ("DQN", "EXPR"), ("DQN", "PPROP"),
                                     ("DDPG", "EXPR")])),
                    {cells[2]: True, cells[3]: False}, {"c1": "supported", "c2": "contradicted"})
    result = compare(a, b)
    assert [c["verdict"] for c in result["cells"]] == ["same", "same method", "differs, a tie", "differs",
                                                       "not measured"]
    assert result["cell_counts"] == {"same": 1, "same method": 1, "differs, a tie": 1, "differs": 1,
                                     "not measured": 1}
    assert [c["same"] for c in result["claims"]] == [True, False] and result["claims_same"] == 1
    text = markdown(result, ("A", "B"))
    assert "| discrete | discrete | non-shaped | DDQN, HER(EXPR) (EG, 64) | DDQN, PPROP (EG, 64) | same method |" in text
    assert "DQN, EXPR (EG, 64) (within noise)" in text and "Claims with the same verdict: 1 of 2." in text


@pytest.mark.parametrize("content, words", [
    (None, "cannot be read"), ("{not json", "is not a lookup table"), ('{"table": 1}', "has no 'table' and 'claims'")])
def test_a_lookup_table_that_is_not_one_is_one_line(tmp_path, content, words):
    bad = tmp_path / "lookup_table.json"
    if content is not None:
        bad.write_text(content)
    code, err = _run("lookup_agreement.py", str(bad), str(bad))
    assert code == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and words in err and str(bad) in err, err


def test_the_peak_runs_in_a_process_held_to_one_thread(monkeypatch):
    """peak_flops: a fresh process per kernel, every BLAS thread count at 1, its printed figure returned."""
    import subprocess

    monkeypatch.syspath_prepend(str(BENCH))
    import lockstep

    calls = []

    def fake(argv, env, **kw):
        calls.append((argv, env))
        return subprocess.CompletedProcess(argv, 0, stdout="1.5e11\n", stderr="")

    monkeypatch.setattr(subprocess, "run", fake)
    assert lockstep.peak_flops("numpy") == 1.5e11
    argv, env = calls[0]
    assert argv[3:] == ["numpy", "0.5", "512,1024,2048"]
    assert all(env[v] == "1" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"))


@pytest.mark.parametrize("kernel", ["torch", "numpy"])
def test_the_peak_is_a_real_measurement_of_each_kernel(monkeypatch, kernel):
    """The script itself, on small squares: a positive throughput below 100 TFLOP/s (one core cannot do more)."""
    monkeypatch.syspath_prepend(str(BENCH))
    import lockstep

    assert 0 < lockstep.peak_flops(kernel, sizes=(32, 64), seconds=0.01) < 1e14


def test_numpy_matmuls_change_only_the_kernel_of_the_groups_products(monkeypatch):
    """benchmarks/lockstep.py --numpy-matmuls: inside NumpyMatmuls a group's update is the same arithmetic
    (float tolerance: another BLAS may round differently), and torch is put back afterwards."""
    import numpy as np
    import torch

    monkeypatch.syspath_prepend(str(BENCH))
    import lockstep

    from selflearn.rl.lockstep import nets as lockstep_nets
    from selflearn.rl.build import build
    from selflearn.rl.config import RunConfig

    def group_and_batch():
        methods = [build(RunConfig(env="bitflip", method="ddqn", memory="expr", n_bits=4, hidden=(16, 16),
                                   seed=s)).method for s in (0, 1)]
        rng = np.random.default_rng(0)
        return lockstep_nets.stack_methods(methods), (
            rng.random((2, 8, 4), dtype=np.float32), rng.integers(0, 4, (2, 8)), rng.random((2, 8), dtype=np.float32),
            rng.random((2, 8, 4), dtype=np.float32), np.zeros((2, 8), np.float32), np.ones((2, 8), np.float32))

    group, batch = group_and_batch()
    td_torch = group.update(*batch)
    group_np, batch = group_and_batch()
    calls = []
    real = lockstep._TorchWithNumpyBmm.bmm
    monkeypatch.setattr(lockstep._TorchWithNumpyBmm, "bmm", staticmethod(lambda a, b: calls.append(1) or real(a, b)))
    with lockstep.NumpyMatmuls():
        assert lockstep_nets.torch is not torch
        td_numpy = group_np.update(*batch)
    assert lockstep_nets.torch is torch and calls            # numpy did the products; torch is back
    np.testing.assert_allclose(td_numpy, td_torch, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(group_np.q.flat, group.q.flat, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("k", [1, 3])   # a group of one keeps the single agent's (out, in) layout, larger ones W^T
def test_the_native_update_is_the_lockstep_update_to_float_tolerance(monkeypatch, k):
    """benchmarks/native_update.py (numba) must compute the DDQN group update itself (|TD|, Adam, the soft
    target update), or timing it against the code's update would compare different work."""
    import numpy as np

    monkeypatch.syspath_prepend(str(BENCH))
    from native_update import ddqn_group_update

    from selflearn.rl.build import build
    from selflearn.rl.config import RunConfig
    from selflearn.rl.lockstep.nets import stack_methods

    batch = 16
    group = stack_methods([build(RunConfig(env="bitflip", method="ddqn", memory="expr", explore="eg", n_bits=4,
                                           seed=s, batch_size=batch, hidden=(8, 8))).method for s in range(k)])
    assert group.q.transposed == (k > 1)
    o = group.optimizer
    flat, target = group.q.flat.numpy().copy(), group.q_target.flat.numpy().copy()
    grad, m, v, td = np.zeros_like(flat), o.m.numpy().copy(), o.v.numpy().copy(), np.empty((k, batch), np.float32)
    layout = np.array(group.q.layout, np.int64)
    initial = flat.copy()
    rng = np.random.default_rng(2)
    dim = group.q.layout[0][3]
    for t in range(1, 6):
        obs, next_obs = (rng.integers(0, 2, (k, batch, dim)).astype(np.float32) for _ in range(2))
        action = rng.integers(0, group.n_actions, (k, batch)).astype(np.int64)
        reward, weights = rng.random((k, batch), dtype=np.float32), rng.random((k, batch), dtype=np.float32)
        done = (rng.random((k, batch)) < 0.3).astype(np.float32)
        td_code = group.update(obs, action, reward, next_obs, done, weights)
        ddqn_group_update(flat, target, grad, m, v, o.t, layout, group.q.transposed, obs, action, reward, next_obs,
                          done, weights, group.gamma, group.tau, o.lr, o.betas[0], o.betas[1], o.eps, td)
        assert o.t == t
        np.testing.assert_allclose(td, td_code, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(flat, group.q.flat.numpy(), rtol=0, atol=1e-5)
        np.testing.assert_allclose(target, group.q_target.flat.numpy(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(m, o.m.numpy(), rtol=1e-3, atol=1e-7)
    assert np.abs(flat - initial).max() > 1e-3      # five Adam steps moved the weights: the check compared work
    # the timing's twin, compiled with numba's zero-division checks, is the same Adam step
    from native_update import adam_and_target, adam_and_target_checked

    args = [x.copy() for x in (flat, target, grad, m, v)]
    twin = [x.copy() for x in args]
    scalars = [np.float32(x) for x in (o.lr, o.betas[0], o.betas[1], o.eps, group.tau)]
    adam_and_target(*args, 7, *scalars)
    adam_and_target_checked(*twin, 7, *scalars)
    for a, b in zip(args, twin):
        np.testing.assert_array_equal(a, b)


def test_the_native_shadow_times_every_update_of_a_ddqn_group_without_changing_its_run(monkeypatch):
    """benchmarks/lockstep.py --native-update: NativeShadow runs the native update beside each of a DDQN
    group's updates on the same batch and state (its |TD| must match the group's), times only that call,
    leaves the group's own results untouched, puts the stacked update back, and refuses a DQN group."""
    monkeypatch.syspath_prepend(str(BENCH))
    from lockstep import NativeShadow, UpdateClock

    from selflearn.rl.config import RunConfig
    from selflearn.rl.lockstep.group import train_group
    from selflearn.rl.lockstep.nets import StackedQ

    def cfgs(method):
        return [RunConfig(env="bitflip", method=method, memory="her", explore="eg", n_bits=4, seed=s, episodes=3,
                          batch_size=16, hidden=(16, 16), learning_starts=8, max_episode_steps=20, eval_every=1,
                          eval_episodes=1) for s in range(2)]

    own_update = StackedQ.update
    with UpdateClock() as updates:
        plain = train_group(cfgs("ddqn"))
    with NativeShadow() as shadow:
        shadowed = train_group(cfgs("ddqn"))
    assert StackedQ.update is own_update
    assert updates.calls > 0 and shadow.calls == updates.calls
    assert shadow.entries == 2 * 16 * shadow.calls and shadow.off <= 1e-3 * shadow.entries   # the script's rule
    assert shadow.seconds > 0.0
    def run_record(results):     # everything but the wall-clock seconds
        return [(r["eval_curve"], [{k: v for k, v in m.items() if k != "seconds"} for m in r["metrics"]])
                for r in results]

    assert run_record(shadowed) == run_record(plain)      # the group's run is its own
    with pytest.raises(ValueError, match="DDQN"), NativeShadow():
        train_group(cfgs("dqn"))
    assert StackedQ.update is own_update


def test_a_benchmark_stopped_with_ctrl_c_says_so_in_one_line(monkeypatch, capsys):
    """bench_args.run: Ctrl-C during a benchmark is one line on stderr and exit 130, no traceback."""
    monkeypatch.syspath_prepend(str(BENCH))
    import bench_args

    def main():
        print("| a row |")
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as stop:
        bench_args.run(main)
    assert stop.value.code == 130
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err, err


def test_checks_cost_prints_both_figures():
    """benchmarks/checks_cost.py at a toy size: the planning time and the env step cost, one line each."""
    proc = subprocess.run([sys.executable, str(BENCH / "checks_cost.py"), "--episodes", "1", "--sims", "2",
                           "--rounds", "1", "--steps", "50"], capture_output=True, text=True, cwd=BENCH, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "planning: 1 light-dark episodes at 2 sims" in proc.stdout and "through CheckedEnv" in proc.stdout

"""``selflearn pgp ...``: Part B learning (PGP, SF-PGP, IGP), issue 6.

    selflearn pgp collect --episodes 100 --out results/pgp/data/histories.npz [--sims 100] [--workers 2] [--world W]
    selflearn pgp train --data results/pgp/data/histories.npz --method all --out results/pgp/models [--steps N]
    selflearn pgp run [--out results/pgp] [--workers 2] [--quick]      # the whole pipeline with defaults
        [--train-seeds 0,1,2] [--choose policy-phase,c --validation-seed 10000 --validation-episodes 50]
    selflearn pgp report --out results/pgp                             # report.md again from the run's files
    selflearn plan --planner pgp --model results/pgp/models --sims 10 --episodes 100

``train --method all`` writes ``OUT/pgp``, ``OUT/sf-pgp`` and ``OUT/igp``; ``selflearn plan --model`` accepts
either such a folder of folders or one model's folder. The work is done by
:mod:`selflearn.partB.pipeline`; this module only reads the flags.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from selflearn.cli.app import app
from selflearn.cli.plan import count
from selflearn.core.errors import UserError

pgp_app = typer.Typer(help="PGP: learn to guide POMCPOW from its own search trees (collect, train, run).",
                      no_args_is_help=True)
app.add_typer(pgp_app, name="pgp")


def _params(pairs: list[str], hint: bool) -> dict:
    """The POMCPOW parameters given on the command line (validated; only the keys given)."""
    from selflearn.partB.evaluator import parse_params

    given = {p.split("=", 1)[0].strip() for p in pairs}
    params = parse_params(list(pairs) + (["first_step_hint=1"] if hint else [])).to_dict()
    return {k: v for k, v in params.items() if k in given or (hint and k == "first_step_hint")}


#: the run_cmd options that ``--quick`` replaces with its own values
QUICK_BUDGETS = ("episodes", "data_sizes", "eval_sims", "eval_episodes", "study_sims")


def _given_flags(ctx: typer.Context, names: tuple[str, ...]) -> list[str]:
    """The flags (as the command declares them, e.g. ``--sims`` for ``eval_sims``) of the options ``names``
    that were given on the command line, not left at their defaults."""
    given = []
    for param in ctx.command.params:
        source = ctx.get_parameter_source(param.name) if param.name in names else None
        if source is not None and source.name == "COMMANDLINE":
            given.append(param.opts[0])
    return given


def _ints(text: str, name: str) -> tuple[int, ...]:
    try:
        vals = tuple(sorted({int(x) for x in text.split(",") if x.strip()}))
    except ValueError:
        raise UserError(f"{name} {text!r}: expected positive integers like 10,100") from None
    if not vals or min(vals) < 1:
        raise UserError(f"{name} {text!r}: expected positive integers like 10,100")
    return vals


def _floats(text: str, name: str) -> tuple[float, ...]:
    """'5,10,100' -> (5.0, 10.0, 100.0); '' -> (); anything else: one UserError."""
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{name} {text!r}: expected positive numbers like 5,10,100") from None
    if any(not (v > 0 and v < float("inf")) for v in vals):
        raise UserError(f"{name} {text!r}: expected positive numbers like 5,10,100")
    return vals


@pgp_app.command("collect")
def collect_cmd(
    episodes: int = typer.Option(100, "--episodes", parser=count, metavar="INTEGER",
                                 help="planning episodes (the reference used 10, 100 and 1000; at most 10^6)"),
    out: Path = typer.Option(Path("results/pgp/data/histories.npz"), "--out",
                             help="dataset file (.npz) to create; an existing file is never replaced"),
    sims: int = typer.Option(100, "--sims", parser=count, metavar="INTEGER",
                             help="simulations per step of the unguided POMCPOW (at most 10^7)"),
    particles: int = typer.Option(100, "--particles", parser=count, metavar="INTEGER",
                                  help="particles of the belief (the filter must fit in memory)"),
    seed: int = typer.Option(100_000, "--seed", help="first episode seed (evaluation uses 0..; keep them apart)"),
    workers: int = typer.Option(1, "--workers", help="worker processes"),
    ray_address: str = typer.Option(None, "--ray-address", help="collect on a Ray cluster"),
    domain: str = typer.Option("lightdark", "--domain"),
    param: list[str] = typer.Option([], "--param", "-p", help="POMCPOW parameter NAME=VALUE"),
    hint: bool = typer.Option(False, "--hint", help="the reference's first-step action hint"),
    keep_failures: float = typer.Option(1.0, "--keep-failures", help="share of failure histories kept (bounds large files)"),
    world: str = typer.Option(None, "--world", help="where executed actions run: mujoco (fetch domains' default), "
                                                    "analytic, or module:Class, a world of your own (a real robot)"),
) -> None:
    """Run unguided POMCPOW episodes and save every simulated history and executed episode."""
    from selflearn.partB.pipeline import PARTS, collect
    from selflearn.core.fileio import DATASET, check_output

    # hours of search are not written over a file; the collection's own OUT.parts/ is resumed
    check_output(out, "--out dataset", DATASET, want="file", beside=PARTS)

    ds = collect(out, episodes, sims, seed, workers, domain, _params(param, hint), n_particles=particles,
                 keep_failures=keep_failures, ray_address=ray_address, progress=True, overwrite=False,
                 what="--out dataset", world=world)
    typer.echo(f"wrote {out}: {json.dumps(ds.summary())}, {ds.memory()}")


@pgp_app.command("train")
def train_cmd(
    data: Path = typer.Option(..., "--data", help="dataset file from 'selflearn pgp collect'"),
    method: str = typer.Option("all", "--method", help="pgp, sf-pgp, igp or all"),
    out: Path = typer.Option(Path("results/pgp/models"), "--out", help="model folder (with --method all: one subfolder each)"),
    steps: int = typer.Option(None, "--steps", help="gradient steps at most (default 10000; early stopping usually ends sooner)"),
    lr: float = typer.Option(None, "--lr", help="learning rate (default 1e-3; reference 1e-4)"),
    episodes: int = typer.Option(None, "--episodes", help="train on the first N planning episodes of the data only"),
    reference: bool = typer.Option(False, "--reference", help="the reference code's sizes (width 128, 3 layers, batch 4096, 64x64 VAE)"),
    seed: int = typer.Option(0, "--seed"),
    policy_phase: Optional[bool] = typer.Option(None, "--policy-phase/--no-policy-phase",
                                                help="train each VAE alone after model selection (default: the "
                                                     "data's domain's choice: on for fetching, off for light-dark)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace the models of an earlier training in --out "
                                                              "(never another kind of output)"),
) -> None:
    """Train PGP, SF-PGP and/or IGP on a dataset; writes safetensors checkpoints and training-curve PNGs."""
    from selflearn.partB.pipeline import LEARNED, train, train_config
    from selflearn.core.limits import check_whole
    from selflearn.plan.history import HistoryBatch

    methods = LEARNED if method == "all" else (method,)
    if any(m not in LEARNED for m in methods):
        raise UserError(f"unknown method {method!r}; choose one of: all, {', '.join(LEARNED)}")
    over = {k: v for k, v in dict(steps=steps, lr=lr, policy_phase=policy_phase).items() if v is not None}
    for m in methods:  # every flag is checked before the data is read
        train_config(m, over, reference, seed)
    if episodes is not None:
        check_whole(episodes, "--episodes")
    claim = _claim_models(out, methods, method == "all", overwrite)   # the rule of every output, before the data
    ds = HistoryBatch.load(data)
    if episodes is not None:
        ds = ds.subset_episodes(episodes)
    with claim():
        for m in methods:
            target = out / m if method == "all" else out
            res = train(ds, m, target, over, reference, seed, progress=True, dataset_path=str(data))
            acc = ", ".join(f"{k} {v:.3f}" for k, v in res.heldout.items() if k.startswith("acc"))
            typer.echo(f"{m}: {target} ({res.seconds:.0f} s, best step {res.best_step}; held-out {acc})")


def _claim_models(out: Path, methods: tuple[str, ...], each: bool, overwrite: bool):
    """Check ``pgp train --out`` by the rule of every output (``core.fileio.check_output``): a folder of
    another kind (a Part A checkpoint, a single model where ``--method all`` puts one folder per method,
    or the other way round) is refused; a finished model of an earlier training is replaced only with
    ``--overwrite`` (an unfinished one, which nothing can load, is trained again). Returns the claim to hold
    while training: the folder locked, the check repeated under the lock."""
    from selflearn.core.fileio import PGP_MODEL, PGP_MODELS, check_output, claim_output
    from selflearn.pgp.checkpoint import is_complete

    fix = "; give another --out folder, or pass --overwrite to replace it"
    kind = PGP_MODELS if each else PGP_MODEL

    def own() -> bool:  # only unfinished saves there: nothing is lost by training again
        return not any(is_complete(out / m if each else out) for m in methods)

    def check() -> None:
        check_output(out, "--out", kind, own=own, overwrite=overwrite, fix=fix)
        for m in methods if each else ():
            check_output(out / m, "--out", PGP_MODEL, own=lambda: not is_complete(out / m), overwrite=overwrite,
                         fix=fix)

    check()

    @contextmanager
    def claim():
        with claim_output(out, "--out", kind, own=own, overwrite=overwrite, fix=fix):
            check()
            yield

    return claim


@pgp_app.command("run")
def run_cmd(
    ctx: typer.Context,
    out: Path = typer.Option(Path("results/pgp"), "--out", help="output folder (data, models, results, report)"),
    workers: int = typer.Option(2, "--workers", help="worker processes"),
    ray_address: str = typer.Option(None, "--ray-address", help="run the episodes on a Ray cluster"),
    episodes: int = typer.Option(100, "--episodes", help="planning episodes of data of the main models"),
    data_sizes: str = typer.Option("10,100", "--data-sizes",
                                   help="data-size study sizes (one above --episodes collects the episodes it needs)"),
    eval_sims: str = typer.Option("1,10,20,40,60,80,100", "--sims", help="simulation budgets of the sweep"),
    eval_episodes: int = typer.Option(100, "--eval-episodes", help="paired-seed episodes per point"),
    study_sims: str = typer.Option("40", "--study-sims", help="budgets of the data-size study"),
    keep_failures: float = typer.Option(1.0, "--keep-failures", help="share of failure histories kept in the data"),
    steps: int = typer.Option(None, "--steps", help="gradient steps per model"),
    reference: bool = typer.Option(False, "--reference", help="the reference code's network and batch sizes"),
    param: list[str] = typer.Option([], "--param", "-p", help="POMCPOW parameter NAME=VALUE for every run"),
    hint: bool = typer.Option(False, "--hint", help="the reference's first-step action hint"),
    quick: bool = typer.Option(False, "--quick", help="a few-minute run: 10 episodes of data, short training, 20 episodes x 3 budgets"),
    fresh: bool = typer.Option(False, "--fresh", help="recollect and retrain even if files exist"),
    domain: str = typer.Option("lightdark", "--domain", help="the POMDP: lightdark, fetch-known or fetch-unknown"),
    policy_phase: Optional[bool] = typer.Option(None, "--policy-phase/--no-policy-phase",
                                                help="train each VAE alone after model selection (default: the "
                                                     "domain's choice: on for fetching, off for light-dark)"),
    train_seeds: str = typer.Option("0,1,2", "--train-seeds",
                                    help="training seeds: each learned method is trained once per seed on the same "
                                         "data, every model evaluated on the same paired seeds; the verdicts pool "
                                         "them (--quick: 0)"),
    choose: str = typer.Option("", "--choose",
                               help="settings to choose on validation seeds, comma-separated: policy-phase, c "
                                    "(default: none; the evaluation seeds are never used for a choice)"),
    validation_seed: int = typer.Option(10_000, "--validation-seed", help="first validation episode seed (--choose)"),
    validation_episodes: int = typer.Option(50, "--validation-episodes", parser=count, metavar="INTEGER",
                                            help="paired validation episodes per candidate and budget (--choose)"),
    validation_sims: str = typer.Option("10,100", "--validation-sims",
                                        help="budgets the choices are measured at (--choose)"),
    c_values: str = typer.Option("", "--c-values", help="candidates of --choose c (default: 5, the domain's c and "
                                                        "each planner's own)"),
) -> None:
    """The whole pipeline: collect, train PGP/SF-PGP/IGP (once per training seed), choose what --choose names on
    validation seeds, evaluate the four planners, data-size study, report."""
    import sys

    from selflearn.partB.pipeline import PipelineConfig, parse_choices, parse_train_seeds, run_pipeline

    common = dict(out=str(out), workers=workers, ray_address=ray_address, params=_params(param, hint), fresh=fresh,
                  reference=reference, domain=domain, choose=parse_choices(choose), validation_seed=validation_seed,
                  validation_episodes=validation_episodes, validation_sims=_ints(validation_sims, "--validation-sims"),
                  c_values=_floats(c_values, "--c-values"))
    if not quick or _given_flags(ctx, ("train_seeds",)):
        common["train_seeds"] = parse_train_seeds(train_seeds)
    sizes, budgets = _ints(data_sizes, "--data-sizes"), _ints(eval_sims, "--sims")
    study = _ints(study_sims, "--study-sims") if study_sims.strip() else ()
    cfg = PipelineConfig(episodes=episodes, data_sizes=sizes, eval_sims=budgets, eval_episodes=eval_episodes,
                         study_sims=study, keep_failures=keep_failures, **common)
    cfg.check()  # every flag, those --quick replaces (--episodes, --eval-episodes, ...) too
    if quick:
        # --quick sets the budgets; one given beside it would be silently dropped, so it is refused
        given = _given_flags(ctx, QUICK_BUDGETS)
        if given:
            raise UserError(f"--quick sets its own budgets, so {', '.join(given)} would be ignored; drop "
                            f"{'them' if len(given) > 1 else 'it'} or drop --quick")
        cfg = PipelineConfig.quick(**common, keep_failures=keep_failures)
    if steps is not None:
        cfg.train = {**cfg.train, "steps": steps}
    if policy_phase is not None:
        cfg.train = {**cfg.train, "policy_phase": policy_phase}
    cfg.check()  # the flags added after --quick (--policy-phase beside --choose policy-phase) too
    result = run_pipeline(cfg, log=typer.echo, command=" ".join(["selflearn"] + sys.argv[1:]))
    for c in result["claims"]:
        typer.echo(f"- {c['claim']}: {c['measured']} -> {c['verdict']}")


@pgp_app.command("report")
def report_cmd(
    out: Path = typer.Option(Path("results/pgp"), "--out", help="the folder of a 'selflearn pgp run'"),
) -> None:
    """Write report.md, summary.json and the figures of a pipeline run again from its files (run.json,
    results.sqlite, timings.json, guided_cost.json), training and evaluating nothing."""
    from selflearn.partB.pipeline import regenerate

    result = regenerate(out, log=typer.echo)
    for c in result["claims"]:
        typer.echo(f"- {c['claim']}: {c['measured']} -> {c['verdict']}")

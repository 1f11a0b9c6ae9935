"""PGP checkpoints: safetensors + JSON config round trip; corrupt or mismatched files are one UserError."""

import json

import pytest
import torch

from selflearn.core.errors import UserError
from selflearn.pgp.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from selflearn.pgp.networks import GuideModel, NetConfig

CFG = NetConfig(d_model=16, n_layers=1, n_heads=1, d_ff=32, max_len=32, head_hidden=16, vae_hidden=16, latent_dim=4)


def make(tmp_path, method="pgp"):
    torch.manual_seed(0)
    model = GuideModel(CFG)
    ck = Checkpoint(method=method, model=model, train={"steps": 3}, dataset={"episodes": 2, "domain": "lightdark"},
                    calibration={"a": 0.5, "b": -1.0}, action_low=[-2, -2], action_high=[2, 2])
    return model, save_checkpoint(ck, tmp_path / method)


def test_round_trip_restores_weights_config_and_calibration(tmp_path):
    model, d = make(tmp_path)
    ck = load_checkpoint(d)
    assert ck.method == "pgp" and ck.model.cfg == CFG
    assert ck.calibration == {"a": 0.5, "b": -1.0} and ck.dataset["episodes"] == 2 and ck.train["steps"] == 3
    for (k, v), (k2, v2) in zip(model.state_dict().items(), ck.model.state_dict().items()):
        assert k == k2 and torch.equal(v, v2)
    x = torch.randn(1, 2), torch.randn(1, 4, 2), torch.randn(1, 4, 2)
    model.eval()
    with torch.no_grad():
        assert torch.allclose(model.net.encode(*x), ck.model.net.encode(*x))
    # a folder of folders resolves by method; a wrong method is refused
    assert load_checkpoint(tmp_path, "pgp").method == "pgp"
    with pytest.raises(UserError, match="is a 'pgp' model, not 'igp'"):
        load_checkpoint(d, "igp")


def test_corrupt_weights_are_one_clear_error(tmp_path):
    _, d = make(tmp_path)
    raw = (d / "model.safetensors").read_bytes()
    (d / "model.safetensors").write_bytes(raw[: len(raw) // 2])  # truncated
    with pytest.raises(UserError, match="not a readable safetensors file"):
        load_checkpoint(d)
    (d / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(UserError, match="not a readable safetensors file"):
        load_checkpoint(d)


def test_corrupt_or_mismatched_config_is_one_clear_error(tmp_path):
    _, d = make(tmp_path)
    cfg_path = d / "config.json"
    good = json.loads(cfg_path.read_text())
    cfg_path.write_text("{not json")
    with pytest.raises(UserError, match="not valid JSON"):
        load_checkpoint(d)
    cfg_path.write_text(json.dumps({**good, "format": "something-else"}))
    with pytest.raises(UserError, match="checkpoint format"):
        load_checkpoint(d)
    cfg_path.write_text(json.dumps({**good, "method": "dqn"}))
    with pytest.raises(UserError, match="names method"):
        load_checkpoint(d)
    cfg_path.write_text(json.dumps({**good, "net": {**good["net"], "d_model": 32}}))  # weights are 16 wide
    with pytest.raises(UserError, match="does not match the shapes"):
        load_checkpoint(d)
    cfg_path.write_text(json.dumps({**good, "net": {**good["net"], "width": 3}}))
    with pytest.raises(UserError, match="malformed network settings"):
        load_checkpoint(d)


def test_missing_checkpoint_and_non_finite_weights(tmp_path):
    with pytest.raises(UserError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nothing")
    model, _ = make(tmp_path)
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    save_checkpoint(Checkpoint(method="igp", model=model), tmp_path / "nan")
    with pytest.raises(UserError, match="non-finite"):
        load_checkpoint(tmp_path / "nan")


def test_guide_factory_refuses_a_corrupt_checkpoint_and_cli_reports_a_corrupt_dataset(tmp_path, capsys):
    from selflearn.cli import main
    from selflearn.pgp.guides import make_guide

    _, d = make(tmp_path)
    (d / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(UserError, match="not a readable safetensors file"):
        make_guide("pgp", tmp_path)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(SystemExit) as exc:
        main(["pgp", "train", "--data", str(bad), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2
    assert len(err) == 1 and "not a selflearn history file" in err[0]


@pytest.mark.parametrize("edit, match", [
    ({"action_low": "x"}, "action_low"),
    ({"action_low": [float("nan"), -2.0]}, "action_low"),
    ({"action_high": [2.0, float("inf")]}, "action_high"),
    ({"action_high": [2.0, 2.0, 2.0]}, "list of 2 finite numbers"),  # the action dimension is 2
    ({"action_low": [3.0, -2.0]}, "above action_high"),
    ({"calibration": None}, "calibration"),
    ({"calibration": {"a": float("nan"), "b": 0.0}}, "calibration"),
    ({"calibration": {"a": 1.0, "b": float("-inf")}}, "calibration"),
    ({"calibration": {"a": 1.0}}, "calibration"),
    ({"extra": []}, "extra"),
])
def test_non_finite_or_malformed_calibration_and_action_box_are_refused_at_load(tmp_path, edit, match):
    _, d = make(tmp_path)
    cfg_path = d / "config.json"
    cfg_path.write_text(json.dumps({**json.loads(cfg_path.read_text()), **edit}))  # NaN/inf written as JSON NaN
    with pytest.raises(UserError, match=match):
        load_checkpoint(d)


def test_weights_of_another_save_are_refused_and_old_checkpoints_without_the_hash_still_load(tmp_path):
    _, d = make(tmp_path, "pgp")
    torch.manual_seed(1)  # another model of the same shapes: its weights fit, but belong to another save
    other = save_checkpoint(Checkpoint(method="igp", model=GuideModel(CFG)), tmp_path / "igp")
    good = (d / "model.safetensors").read_bytes()
    (d / "model.safetensors").write_bytes((other / "model.safetensors").read_bytes())
    with pytest.raises(UserError, match="belongs to another save"):
        load_checkpoint(d)
    (d / "model.safetensors").write_bytes(good)
    assert load_checkpoint(d).method == "pgp"
    # a checkpoint written before the hash was recorded (no weights_sha256) loads as before
    cfg = json.loads((d / "config.json").read_text())
    assert "weights_sha256" in cfg
    del cfg["weights_sha256"]
    (d / "config.json").write_text(json.dumps(cfg))
    (d / "model.safetensors").write_bytes((other / "model.safetensors").read_bytes())
    assert load_checkpoint(d).method == "pgp"


def test_the_same_model_saved_again_is_the_same_file_and_keys_the_same_results(tmp_path):
    """Two runs that train the same weights give the same weights file, byte for byte, and the same model
    hash (which keys the model's stored evaluations), whatever their folders, data paths and wall times;
    any change to the settings, the calibration or one weight gives another hash."""
    from safetensors.torch import save_file

    from selflearn.partB.evaluator import model_hash
    from selflearn.pgp.checkpoint import model_identity
    from selflearn.plan.registry import PLANNERS

    torch.manual_seed(0)
    model = GuideModel(CFG)
    entry = PLANNERS.get("pgp")

    def save(name, **changes):
        ck = Checkpoint(method="pgp", model=model, train={"steps": 3}, calibration={"a": 0.5, "b": -1.0},
                        dataset={"episodes": 2, "path": f"{name}/histories.npz", "collect_seconds": len(name)},
                        extra={"best_step": 3, "seconds": 0.1 * len(name)}, action_low=[-2, -2], action_high=[2, 2])
        for key, value in changes.items():
            setattr(ck, key, value)
        return save_checkpoint(ck, tmp_path / name)

    runs = [save("r" * (i + 1)) for i in range(8)]  # safetensors orders a metadata table anew on each save
    assert len({(d / "model.safetensors").read_bytes() for d in runs}) == 1
    assert len({(d / "config.json").read_text() for d in runs}) == 8       # the run records differ
    assert len({model_hash(entry, str(d)) for d in runs}) == 1
    load_checkpoint(runs[0])

    other = {model_hash(entry, str(save("calibration", calibration={"a": 0.5, "b": -0.9}))),
             model_hash(entry, str(save("settings", train={"steps": 4})))}
    saved = {k: v.clone() for k, v in model.state_dict().items()}
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] += 1e-6
    other.add(model_hash(entry, str(save("weight"))))
    assert len(other) == 3 and model_hash(entry, str(runs[0])) not in other

    # a folder saved before the weights file had one metadata entry (two entries, in either order) keeps
    # the identity of its tensors
    model.load_state_dict(saved)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    old = save("old")
    save_file(state, str(old / "model.safetensors"), metadata={"format": "selflearn.pgp.checkpoint/1", "method": "pgp"})
    assert model_identity(old) == model_identity(runs[0])


def test_a_save_stopped_between_its_two_files_is_not_taken_for_a_finished_model(tmp_path):
    """save_checkpoint renames the config into place before the weights, and ``is_complete`` accepts a
    folder only when its weights are the ones its config records: a stop between the two renames leaves a
    folder the pipeline trains again (never a new config read with old weights, nor a crash on rerun)."""
    import shutil

    from selflearn.pgp.checkpoint import is_complete

    _, d = make(tmp_path)
    assert is_complete(d)
    torch.manual_seed(1)
    newer = save_checkpoint(Checkpoint(method="pgp", model=GuideModel(CFG)), tmp_path / "newer")
    # overwriting d, stopped after the config's rename: the new config beside the old weights
    shutil.copy(newer / "config.json", d / "config.json")
    assert not is_complete(d)
    with pytest.raises(UserError, match="belongs to another save"):
        load_checkpoint(d)
    # a new folder, stopped after the config's rename: no weights yet
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(newer / "config.json", fresh / "config.json")
    assert not is_complete(fresh) and not is_complete(tmp_path / "missing")
    (fresh / "config.json").write_text("{not json")
    (fresh / "model.safetensors").write_bytes((newer / "model.safetensors").read_bytes())
    assert not is_complete(fresh)
    # a checkpoint from before the hash was recorded counts as finished
    cfg = json.loads((newer / "config.json").read_text())
    del cfg["weights_sha256"]
    (newer / "config.json").write_text(json.dumps(cfg))
    assert is_complete(newer)


def test_the_pipeline_trains_again_a_model_whose_save_was_cut_off(tmp_path, monkeypatch):
    """``train_step`` reuses only finished saves; weights beside a config of another save are trained
    again, with a line saying so."""
    import shutil

    from selflearn.partB import pipeline

    models = tmp_path / "models"
    _, done = make(models, "pgp")
    torch.manual_seed(1)
    other = save_checkpoint(Checkpoint(method="igp", model=GuideModel(CFG)), tmp_path / "other")
    cut = models / "igp"
    cut.mkdir()
    shutil.copy(other / "model.safetensors", cut / "model.safetensors")
    (cut / "config.json").write_text((done / "config.json").read_text())  # the config of another save
    cfg = pipeline.PipelineConfig(out=str(tmp_path), planners=("pgp", "igp"), study_methods=())
    trained, lines = [], []
    monkeypatch.setattr(pipeline, "_train_parallel", lambda todo, *a: trained.extend(t["method"] for t in todo) or iter(()))
    pipeline.train_step(cfg, models, tmp_path / "data.npz", lines.append)
    assert trained == ["igp"]
    assert any("reusing" in line and line.endswith("pgp") for line in lines)
    assert any("unfinished save" in line and "igp" in line for line in lines)

"""Training: overfitting a tiny dataset, bit-exact resume, checkpoint round trip and clear load errors."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from afford_studio.policy.checkpoint import CheckpointError, load_policy, read_safetensors
from afford_studio.policy.config import tiny_config
from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.policy.train import _Trainer, train_policy


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    return dict(
        one=write_synthetic_zarr(root / "one.zarr", n_episodes=1, n_points=32, seed=1),
        two=write_synthetic_zarr(root / "two.zarr", n_episodes=2, n_points=32, seed=3),
    )


def _small(**kw):
    base = dict(n_points=32, max_steps=12, checkpoint_every=4, warmup_steps=3, batch_size=8)
    return tiny_config(**{**base, **kw})


def test_resume_is_bit_exact(data, tmp_path):
    cfg = _small()
    a = train_policy(cfg, data["two"], tmp_path / "a", progress=False)
    b1 = train_policy(cfg, data["two"], tmp_path / "b", progress=False, stop_at=6)  # "interrupted" at 6
    assert b1.step == 6 and json.loads((tmp_path / "b" / "latest.json").read_text())["step"] == 6
    b2 = train_policy(cfg, data["two"], tmp_path / "b", progress=False)  # the same call again
    assert b2.resumed_from == 6 and b2.step == a.step == 12
    assert b2.losses == a.losses
    for name in ("model.safetensors", "ema.safetensors"):
        wa = read_safetensors(tmp_path / "a" / "checkpoints" / "step_0000012" / name)
        wb = read_safetensors(tmp_path / "b" / "checkpoints" / "step_0000012" / name)
        assert wa.keys() == wb.keys()
        assert all(torch.equal(wa[k], wb[k]) for k in wa), name
    oa = torch.load(tmp_path / "a" / "checkpoints" / "step_0000012" / "optimizer.pt", weights_only=True)
    ob = torch.load(tmp_path / "b" / "checkpoints" / "step_0000012" / "optimizer.pt", weights_only=True)
    assert oa["lr_scheduler"] == ob["lr_scheduler"]
    for sa, sb in zip(oa["optimizer"]["state"].values(), ob["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    # a finished run rerun is a no-op
    again = train_policy(cfg, data["two"], tmp_path / "a", progress=False)
    assert again.resumed_from == 12 and again.step == 12
    # keep_checkpoints (2) old checkpoints are pruned; the curve and the deployable policy exist
    assert len(list((tmp_path / "a" / "checkpoints").glob("step_*"))) == 2
    assert (tmp_path / "a" / "loss.png").stat().st_size > 1000
    assert (tmp_path / "a" / "policy.safetensors").is_file()


def test_ctrl_c_saves_a_checkpoint_and_the_rerun_continues(data, tmp_path, monkeypatch):
    cfg = _small(max_steps=8)
    orig = _Trainer.train_step

    def interrupted(self):
        if self.step == 5:
            raise KeyboardInterrupt
        return orig(self)

    monkeypatch.setattr(_Trainer, "train_step", interrupted)
    with pytest.raises(KeyboardInterrupt, match="rerun to resume"):
        train_policy(cfg, data["two"], tmp_path / "i", progress=False)
    assert json.loads((tmp_path / "i" / "latest.json").read_text())["step"] == 5
    monkeypatch.undo()
    res = train_policy(cfg, data["two"], tmp_path / "i", progress=False)
    straight = train_policy(cfg, data["two"], tmp_path / "s", progress=False)
    assert res.resumed_from == 5 and res.losses == straight.losses
    assert not list((tmp_path / "i" / "checkpoints").glob("*.tmp*"))


def test_checkpoint_round_trip_and_errors(data, tmp_path):
    cfg = _small(max_steps=4)
    run = tmp_path / "run"
    train_policy(cfg, data["two"], run, progress=False)
    pol = load_policy(run, variant="afforddp", device="cpu")
    ema = read_safetensors(run / "checkpoints" / "step_0000004" / "ema.safetensors")
    sd = pol.state_dict()
    assert all(torch.equal(sd[k], ema[k]) for k in ema) and not pol.training
    # the normalizer travels inside the weights
    assert pol.normalizer.is_fitted("action") and pol.normalizer.is_fitted("state")
    raw = load_policy(run, ema=False, device="cpu")
    model = read_safetensors(run / "checkpoints" / "step_0000004" / "model.safetensors")
    assert all(torch.equal(raw.state_dict()[k], model[k]) for k in model)
    # same weights -> same samples
    ds = WindowDataset(data["two"], cfg.horizon, cfg.n_obs, cfg.n_action, cfg.n_points)
    b = ds.batch(torch.arange(2))
    again = load_policy(run / "checkpoints" / "step_0000004", device="cpu")
    torch.testing.assert_close(
        pol.predict(b["obs"], b["affordance"], seed=1).action, again.predict(b["obs"], b["affordance"], seed=1).action,
        rtol=0, atol=0,
    )

    with pytest.raises(CheckpointError, match=r"is a 'afforddp' policy, expected 'dp3'"):
        load_policy(run, variant="dp3")
    with pytest.raises(CheckpointError, match="contact_traj share one network"):
        load_policy(run, variant="contact_traj")
    with pytest.raises(CheckpointError, match="horizon is 8, expected 16"):
        load_policy(run, expect={"horizon": 16})
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "nowhere")

    # weights that do not fit the stored config: name the file and the mismatch
    bad = tmp_path / "bad"
    shutil.copytree(run / "checkpoints" / "step_0000004", bad)
    state = json.loads((bad / "state.json").read_text())
    state["config"]["down_dims"] = [32, 128]
    (bad / "state.json").write_text(json.dumps(state))
    with pytest.raises(CheckpointError, match=r"ema.safetensors does not fit .* shape mismatches"):
        load_policy(bad)
    state["config"]["variant"] = "dp3"
    state["config"]["down_dims"] = [32, 64]
    (bad / "state.json").write_text(json.dumps(state))
    with pytest.raises(CheckpointError, match="unexpected keys"):
        load_policy(bad)

    missing = tmp_path / "missing"
    shutil.copytree(run / "checkpoints" / "step_0000004", missing)
    (missing / "ema.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"missing file .*ema.safetensors"):
        load_policy(missing)

    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes((run / "policy.safetensors").read_bytes()[:5000])
    with pytest.raises(CheckpointError, match=r"corrupt safetensors file .*corrupt.safetensors"):
        load_policy(corrupt)
    (missing / "state.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"corrupt JSON file .*state.json"):
        load_policy(missing)


def test_resume_refuses_other_config(data, tmp_path):
    cfg = _small(max_steps=4)
    train_policy(cfg, data["two"], tmp_path / "r", progress=False)
    with pytest.raises(CheckpointError, match="different config.*variant"):
        train_policy(_small(max_steps=4, variant="dp3"), data["two"], tmp_path / "r", progress=False)
    # more steps on the same run is allowed (the schedule is re-stretched)
    res = train_policy(_small(max_steps=6), data["two"], tmp_path / "r", progress=False)
    assert res.resumed_from == 4 and res.step == 6


def test_dataset_windows_pad_with_edge_frames(data):
    ds = WindowDataset(data["two"], horizon=8, n_obs=2, n_action=4)
    L = int(ds.episode_ends[0])
    # windows per episode: L - horizon + pad_before + pad_after + 1
    assert len(ds) == sum(int(e) - 8 + 1 + 3 + 1 for e in torch.diff(torch.tensor([0, *ds.episode_ends.tolist()])))
    first = ds.index[0].tolist()
    assert first == [0, 0, 1, 2, 3, 4, 5, 6]  # one frame of padding before the start
    last_of_ep0 = ds.index[L - 8 + 4].tolist()
    assert last_of_ep0[-3:] == [L - 1] * 3  # n_action - 1 = 3 frames of padding after the end
    item = ds[0]
    assert item["obs"]["point_cloud"].shape == (2, 32, 3) and item["obs"]["state"].shape == (2, 16)
    assert item["affordance"]["contact"].shape == (3,) and item["affordance"]["trajectory"].shape == (8, 3)
    assert item["action"].shape == (8, 9)
    assert torch.equal(item["obs"]["state"][0], item["obs"]["state"][1])  # padded by repetition
    with pytest.raises(ValueError, match="points"):
        WindowDataset(data["two"], 8, 2, 4, n_points=64)


def test_dataset_reads_only_committed_episodes(data, tmp_path):
    import zarr

    path = tmp_path / "c.zarr"
    shutil.copytree(data["two"], path)
    root = zarr.open_group(str(path), mode="r+")
    root.attrs["committed_episodes"] = 1
    ds = WindowDataset(path, 8, 2, 4)
    assert ds.n_episodes == 1 and ds.arrays["action"].shape[0] == int(root["meta/episode_ends"][0])


def test_normalizer_is_in_state_dict_and_safe(data):
    pol = AffordancePolicy(tiny_config(normalize_affordance=True))
    ds = WindowDataset(data["two"], 8, 2, 4, 32)
    pol.fit_normalizer(ds.arrays)
    keys = [k for k in pol.state_dict() if k.startswith("normalizer.")]
    assert "normalizer.action.scale" in keys and "normalizer.affordance.offset" in keys
    a = ds.arrays["action"]
    n = pol.normalizer.normalize("action", a)
    assert n.min() >= -1 - 1e-5 and n.max() <= 1 + 1e-5
    torch.testing.assert_close(pol.normalizer.unnormalize("action", n), a)
    const = torch.ones(10, 9)
    pol.normalizer.fit("action", const)  # zero range: finite, maps to 0
    assert torch.equal(pol.normalizer.normalize("action", const), torch.zeros(10, 9))


def test_loss_plot_says_what_the_loss_is(tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    from afford_studio.policy.train import plot_losses

    labels = []
    orig = Axes.set_ylabel
    monkeypatch.setattr(Axes, "set_ylabel", lambda self, text, *a, **k: (labels.append(text), orig(self, text, *a, **k))[1])
    plot_losses(tmp_path / "s.png", [1.0, 0.5], prediction_type="sample")
    plot_losses(tmp_path / "e.png", [1.0, 0.5], prediction_type="epsilon")
    assert labels[0].startswith("action MSE") and labels[1].startswith("noise MSE")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_splits_train_on_the_named_splits_episodes_only_and_resume_must_name_them(tmp_path):
    """``splits`` keeps the episodes collected from those object splits (one store, several protocols); a
    resume with other splits is refused, and a split the store does not hold is a DatasetError naming it."""
    import zarr

    from afford_studio.errors import DatasetError
    from afford_studio.policy.train import split_episodes_of

    p = write_synthetic_zarr(tmp_path / "mixed.zarr", n_episodes=3, n_points=32, seed=5)
    zarr.open_group(str(p), mode="a").attrs["episodes"] = [
        {"split": "seen_instance"}, {"split": "scaled_train"}, {"split": "seen_instance"}]
    assert split_episodes_of(p, ["seen_instance"]) == [0, 2]
    cfg = _small(max_steps=4)
    res = train_policy(cfg, p, tmp_path / "r", progress=False, splits=("seen_instance",))
    tr = _Trainer(cfg, p, tmp_path / "x", "cpu", False, ("seen_instance",))
    assert tr.ds.n_episodes == 2 and _Trainer(cfg, p, tmp_path / "x", "cpu", False).ds.n_episodes == 3
    assert json.loads((tmp_path / "r" / "run.json").read_text())["splits"] == ["seen_instance"]
    assert res.step == 4
    with pytest.raises(CheckpointError, match="splits"):
        train_policy(_small(max_steps=6), p, tmp_path / "r", progress=False, splits=("seen_instance", "scaled_train"))
    with pytest.raises(DatasetError, match=r"no episode of the splits \['family_train'\].*'scaled_train', 'seen_instance'"):
        split_episodes_of(p, ["family_train"])


def test_train_cli_refuses_an_unknown_split_in_one_line(tmp_path, capsys):
    from afford_studio.cli import main

    p = write_synthetic_zarr(tmp_path / "d.zarr", n_episodes=1, n_points=32, seed=1)
    with pytest.raises(SystemExit) as ex:
        main(["train", "--data", str(p), "--out", str(tmp_path / "run"), "--splits", "nope"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and "--splits" in err and "unknown split 'nope'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()

"""Checkpoints under bad input: every malformed run / checkpoint folder is one CheckpointError naming the
file, before a network is built where the shapes are wrong (a config asking for U-Net widths
[16384, 32768] must not allocate gigabytes first), NaN weights and a policy.json that disagrees with the
weights are refused, no pickle ever runs, and nothing on disk changes."""

from __future__ import annotations

import json
import pickle
import struct

import pytest
import torch

from afford_studio.errors import AffordStudioError
from afford_studio.policy import checkpoint as ck
from afford_studio.policy.checkpoint import CheckpointError, load_policy, policy_metadata, read_torch
from afford_studio.policy.config import tiny_config
from afford_studio.policy.policy import AffordancePolicy
from tests.fuzz_util import snapshot


def make_run(root, cfg=None):
    """A run folder as training leaves it (policy.safetensors/json, latest.json, one checkpoint), untrained."""
    cfg = cfg or tiny_config()
    torch.manual_seed(0)
    pol = AffordancePolicy(cfg)
    sd = pol.state_dict()
    step = root / "checkpoints" / "step_0000001"
    ck.atomic_save_safetensors(root / "policy.safetensors", sd, policy_metadata(cfg, 1))
    ck.atomic_write_json(root / "policy.json", {"format": ck.FORMAT, "step": 1, "checkpoint": "checkpoints/step_0000001",
                                                "config": cfg.to_dict(), "weights": "ema"})
    ck.atomic_save_safetensors(step / "ema.safetensors", sd)
    ck.atomic_save_safetensors(step / "model.safetensors", sd)
    ck.atomic_write_json(step / "state.json", {"step": 1, "config": cfg.to_dict()})
    ck.atomic_write_json(root / "latest.json", {"checkpoint": "checkpoints/step_0000001", "step": 1})
    return root, cfg, sd


class Pwned:
    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(MARKER[0]),))


MARKER = [""]


def _edit_json(rel, fn):
    def f(run, cfg, sd):
        p = run / rel
        d = json.loads(p.read_text())
        fn(d)
        p.write_text(json.dumps(d))
    return f


def _write(rel, data):
    def f(run, cfg, sd):
        (run / rel).write_bytes(data if isinstance(data, bytes) else data.encode())
    return f


def _weights(mutate, meta_cfg=None):
    def f(run, cfg, sd):
        sd = {k: v.clone() for k, v in sd.items()}
        mutate(sd)
        ck.atomic_save_safetensors(run / "policy.safetensors", sd, policy_metadata(meta_cfg or cfg, 1))
    return f


def _huge_widths(run, cfg, sd):
    big = cfg.replace(down_dims=(16384, 32768))
    ck.atomic_save_safetensors(run / "policy.safetensors", sd, policy_metadata(big, 1))
    d = json.loads((run / "policy.json").read_text())
    d["config"] = big.to_dict()
    (run / "policy.json").write_text(json.dumps(d))


def _nan(sd):
    k = next(k for k, v in sd.items() if v.is_floating_point() and v.numel() > 1)
    sd[k].view(-1)[0] = float("nan")


def _no_policy_file(run, cfg, sd):
    (run / "policy.safetensors").unlink()
    (run / "policy.json").unlink()


def _then(*fs):
    def f(run, cfg, sd):
        for g in fs:
            g(run, cfg, sd)
    return f


def _meta(config_text):
    def f(run, cfg, sd):
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in sd.items()}, str(run / "policy.safetensors"),
                  metadata={"format": ck.FORMAT, "config": config_text, "step": "1"})
    return f


def _header(n_bytes: int, header: bytes) -> bytes:
    return struct.pack("<Q", n_bytes) + header


CASES = [
    ("nan-weights", _weights(_nan), "policy.safetensors", "NaN or inf"),
    ("inf-weights", _weights(lambda sd: sd[next(iter(sd))].fill_(float("inf"))), "policy.safetensors", "NaN or inf"),
    ("huge-widths", _huge_widths, "policy.safetensors", "shape mismatches"),
    ("widths-disagree-policy-json", _edit_json("policy.json", lambda d: d["config"].update(down_dims=[32, 128])), "policy.json", "disagrees"),
    ("horizon-disagree-policy-json", _edit_json("policy.json", lambda d: d["config"].update(horizon=16)), "policy.json", "disagrees"),
    ("policy-json-not-json", _write("policy.json", "{oops"), "policy.json", "corrupt JSON"),
    ("policy-json-list", _write("policy.json", "[]"), "policy.json", "JSON object"),
    ("policy-json-no-config", _write("policy.json", "{}"), "policy.json", "missing key 'config'"),
    ("policy-json-deep", _write("policy.json", "[" * 100_000 + "]" * 100_000), "policy.json", "nested deeper"),
    ("missing-tensor", _weights(lambda sd: sd.pop(next(iter(sd)))), "policy.safetensors", "missing keys"),
    ("extra-tensor", _weights(lambda sd: sd.update(extra=torch.zeros(3))), "policy.safetensors", "unexpected keys"),
    ("wrong-shape", _weights(lambda sd: sd.update({k: torch.zeros(7) for k in list(sd)[:1]})), "policy.safetensors", "shape mismatches"),
    ("meta-config-not-json", _meta("{oops"), "policy.safetensors", "not valid JSON"),
    ("meta-config-list", _meta("[1, 2]"), "policy.safetensors", "JSON object"),
    ("meta-config-unknown-field", _meta(json.dumps({**tiny_config().to_dict(), "bogus": 1})), "policy.safetensors", "invalid"),
    ("meta-config-string-horizon", _meta(json.dumps({**tiny_config().to_dict(), "horizon": "8"})), "policy.safetensors", "invalid"),
    ("meta-config-bad-variant", _meta(json.dumps({**tiny_config().to_dict(), "variant": "gpt"})), "policy.safetensors", "invalid"),
    ("truncated", lambda run, cfg, sd: (run / "policy.safetensors").write_bytes((run / "policy.safetensors").read_bytes()[:3000]), "policy.safetensors", "corrupt safetensors"),
    ("empty", _write("policy.safetensors", b""), "policy.safetensors", "corrupt safetensors"),
    ("header-lies", _write("policy.safetensors", _header(10 ** 12, b"{}")), "policy.safetensors", "corrupt safetensors"),
    ("header-garbage", _write("policy.safetensors", _header(8, b"\xff" * 8)), "policy.safetensors", "corrupt safetensors"),
    ("pickle-as-safetensors", lambda run, cfg, sd: (run / "policy.safetensors").write_bytes(pickle.dumps(Pwned())), "policy.safetensors", "corrupt safetensors"),
    ("latest-no-key", _then(_no_policy_file, _write("latest.json", "{}")), "latest.json", "missing key 'checkpoint'"),
    ("latest-escape", _then(_no_policy_file, _write("latest.json", json.dumps({"checkpoint": "../../elsewhere"}))), "latest.json", "inside the run"),
    ("latest-absolute", _then(_no_policy_file, _write("latest.json", json.dumps({"checkpoint": "/etc"}))), "latest.json", "inside the run"),
    ("latest-number", _then(_no_policy_file, _write("latest.json", json.dumps({"checkpoint": 5}))), "latest.json", "inside the run"),
    ("latest-not-json", _then(_no_policy_file, _write("latest.json", "nope")), "latest.json", "corrupt JSON"),
    ("state-no-config", _then(_no_policy_file, _write("checkpoints/step_0000001/state.json", '{"step": 1}')), "state.json", "missing key 'config'"),
    ("state-config-list", _then(_no_policy_file, _write("checkpoints/step_0000001/state.json", '{"config": []}')), "state.json", "JSON object"),
    ("ema-nan", _then(_no_policy_file, lambda run, cfg, sd: ck.atomic_save_safetensors(
        run / "checkpoints/step_0000001/ema.safetensors", {k: (v.clone().fill_(float("nan")) if v.is_floating_point() else v) for k, v in sd.items()})),
     "ema.safetensors", "NaN or inf"),
    ("empty-folder", lambda run, cfg, sd: [p.unlink() for p in run.iterdir() if p.is_file()], "run", "holds no policy"),
]


@pytest.mark.parametrize("case, breakage, file, message", CASES, ids=[c[0] for c in CASES])
def test_bad_checkpoint_is_one_typed_error_and_changes_nothing(tmp_path, monkeypatch, case, breakage, file, message):
    run, cfg, sd = make_run(tmp_path / "run")
    MARKER[0] = str(tmp_path / "pwned")
    breakage(run, cfg, sd)
    before = snapshot(tmp_path)
    built = []
    real_init = AffordancePolicy.__init__

    def spy_init(self, c):
        built.append(tuple(c.down_dims))
        if max(c.down_dims) > 4096:
            raise AssertionError("a network was built from a config whose shapes do not fit the file")
        real_init(self, c)

    monkeypatch.setattr(AffordancePolicy, "__init__", spy_init)
    with pytest.raises(CheckpointError) as err:
        load_policy(run, device="cpu")
    assert isinstance(err.value, AffordStudioError)
    assert file in str(err.value) and message in str(err.value), str(err.value)
    if message in ("shape mismatches", "missing keys", "unexpected keys", "disagrees"):
        assert built == []  # refused from the header, before allocating
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "pwned").exists()


def test_the_untouched_run_loads(tmp_path):
    run, cfg, sd = make_run(tmp_path / "run")
    pol = load_policy(run, device="cpu")
    assert all(torch.equal(pol.state_dict()[k], v) for k, v in sd.items())
    _no_policy_file(run, cfg, sd)
    assert load_policy(run, device="cpu").cfg == cfg  # through latest.json -> state.json


def test_expected_shapes_allocate_nothing_for_huge_widths():
    shapes = ck.expected_shapes(tiny_config().replace(down_dims=(16384, 32768)))
    assert sum(torch.Size(s).numel() for s in shapes.values()) > 10 ** 9  # meta tensors: no memory behind them


def test_optimizer_pickle_never_runs(tmp_path):
    MARKER[0] = str(tmp_path / "pwned")
    p = tmp_path / "optimizer.pt"
    torch.save({"x": Pwned()}, str(p))
    with pytest.raises(CheckpointError, match="corrupt or unsafe torch file"):
        read_torch(p)
    assert not (tmp_path / "pwned").exists()

"""`afford-studio train` and `afford-studio bench-policy` end to end on a synthetic zarr (a few steps)."""

from __future__ import annotations

import json

import pytest
import torch

from afford_studio.cli import COMMANDS, main
from afford_studio.policy.bench import run_bench
from afford_studio.policy.checkpoint import load_policy
from afford_studio.policy.config import tiny_config
from afford_studio.policy.synthetic import write_synthetic_zarr


def test_commands_registered():
    assert COMMANDS["train"] == "afford_studio.policy.commands:train"
    assert COMMANDS["bench-policy"] == "afford_studio.policy.commands:bench_policy"


def test_train_cli_writes_checkpoint_and_curve_and_resumes(tmp_path, capsys):
    data = write_synthetic_zarr(tmp_path / "d.zarr", n_episodes=2, n_points=64, seed=0)
    out = tmp_path / "run"
    args = ["train", "--data", str(data), "--out", str(out), "--variant", "contact", "--n-points", "64",
            "--batch-size", "8", "--checkpoint-every", "2", "--threads", "1", "--no-progress"]
    main(args + ["--steps", "3"])
    assert "3/3 steps" in capsys.readouterr().out
    for f in ("policy.safetensors", "policy.json", "loss.png", "latest.json", "run.json"):
        assert (out / f).is_file(), f
    assert (out / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ck = out / json.loads((out / "latest.json").read_text())["checkpoint"]
    assert {p.name for p in ck.iterdir()} == {
        "model.safetensors", "ema.safetensors", "optimizer.pt", "train_state.safetensors", "state.json"}
    torch.load(ck / "optimizer.pt", weights_only=True)  # no pickled objects
    pol = load_policy(out, variant="contact", device="cpu")
    assert pol.cfg.n_points == 64 and pol.cfg.batch_size == 8 and pol.cfg.max_steps == 3
    main(args + ["--steps", "5"])  # the same command with more steps continues
    assert "resumed from step 3" in capsys.readouterr().out
    assert json.loads((out / "latest.json").read_text())["step"] == 5


def test_bench_numbers(tmp_path):
    res = run_bench(cfg=tiny_config(), threads=1, repeats=2, warmup=1)
    for k in ("unguided_ms", "guided_ms", "ratio", "encode_ms", "guided_gate_only_ms", "unguided_eta1_ms"):
        assert res[k] > 0, k
    assert res["inference_steps"] == 10
    out = tmp_path / "b.json"
    main(["bench-policy", "--json", str(out), "--threads", "1", "--repeats", "1", "--warmup", "0"])
    saved = json.loads(out.read_text())
    assert saved["preset"] == "cpu" and saved["n_points"] == 256 and saved["unguided_ms"] > 0

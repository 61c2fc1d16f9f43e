"""`afford-studio dataset view` on every store the readers accept (ours and DP3-shaped ones), and one line
with exit code 2 for every bad input."""

from __future__ import annotations

import numcodecs
import numpy as np
import pytest
import zarr

from afford_studio.cli import main
from afford_studio.eval.rerun_log import ENTITY, read_rrd, read_scalars
from afford_studio.eval.rerun_log_demos import DEMO_ENTITY


def _dp3_store(path, lengths=(7, 5), state_dim=9, action_dim=4, channels=6, attrs=None):
    """A store as DP3's ReplayBuffer writes it: state 9 (agent_pos), action 4, xyz+rgb clouds, no attrs."""
    rng = np.random.default_rng(0)
    T = sum(lengths)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    c = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=1)
    arrays = {"point_cloud": rng.random((T, 20, channels)).astype(np.float32),
              "state": rng.random((T, state_dim)).astype(np.float32),
              "action": rng.uniform(-1, 1, (T, action_dim)).astype(np.float32)}
    for k, v in arrays.items():
        root.create_array(f"data/{k}", shape=v.shape, chunks=(4,) + v.shape[1:], dtype=v.dtype, compressors=c)[...] = v
    ends = np.cumsum(lengths).astype(np.int64)
    root.create_array("meta/episode_ends", shape=ends.shape, dtype=ends.dtype, compressors=None)[...] = ends
    if attrs:
        root.attrs.update(attrs)
    return arrays


def _run(args, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as e:
        main(["dataset", "view", *args])
    err = capsys.readouterr().err.strip()
    return e.value.code, err


def test_dp3_store_shows_clouds_state_and_action(tmp_path, capsys):
    store = tmp_path / "dp3.zarr"
    arrays = _dp3_store(store)
    main(["dataset", "view", str(store)])  # --robot-model is the default: not loaded for a foreign store
    assert "episodes [0, 1], 12 frames" in capsys.readouterr().out
    rrd = tmp_path / "dp3.rrd"
    info = read_rrd(rrd)
    pc = info["/" + ENTITY["point_cloud"]]
    assert pc.rows == 12 and any("colors" in c for c in pc.components)  # DP3's rgb as point colours
    for key, width in (("state", 9), ("action", 4)):
        for j in range(width):
            steps, vals = read_scalars(rrd, f"{DEMO_ENTITY[key]}/{j}")
            assert list(steps) == list(range(12))
            np.testing.assert_allclose(vals, arrays[key][:, j], atol=1e-6)
        assert "/" + f"{DEMO_ENTITY[key]}/{width}" not in info
    # nothing that needs the Panda's joints
    for absent in (ENTITY["tcp"], DEMO_ENTITY["action_path"], DEMO_ENTITY["gripper"], ENTITY["joints"]):
        assert not any(k.startswith("/" + absent) for k in info), absent
    steps, ep = read_scalars(rrd, DEMO_ENTITY["episode"])
    assert list(steps) == [0, 7] and list(ep) == [0.0, 1.0]


def test_our_store_keeps_robot_and_plots_state(tmp_path, capsys):
    from tests.test_studio_demos import _store

    store = tmp_path / "d.zarr"
    _store(store, [4, 3])
    main(["dataset", "view", str(store), "--episodes", "1", "--no-robot-model", "--out", str(tmp_path / "o.rrd")])
    assert "episodes [1], 3 frames" in capsys.readouterr().out
    info = read_rrd(tmp_path / "o.rrd")
    assert info["/" + ENTITY["tcp"]].rows == 3 and info["/" + DEMO_ENTITY["action_path"]].rows == 1
    steps, vals = read_scalars(tmp_path / "o.rrd", f"{DEMO_ENTITY['state']}/15")
    assert list(steps) == [4, 5, 6] and np.allclose(vals, 0.0)  # the quaternion's last component


def _corrupt_zattrs(p):
    (p / ".zattrs").write_text("{not json")


def _corrupt_chunk(p):
    (p / "data" / "state" / "0.0").write_bytes(b"\x00garbage" * 8)


def _decreasing(p):
    a = zarr.open_group(str(p), mode="r+")["meta/episode_ends"]
    a[...] = np.array([7, 3])


def _two_d_ends(p):
    root = zarr.open_group(str(p), mode="r+")
    del root["meta/episode_ends"]
    root.create_array("meta/episode_ends", shape=(2, 1), dtype="int64")[...] = np.array([[7], [12]])


@pytest.mark.parametrize("make, args, message", [
    (None, ["{tmp}/nope.zarr"], "{tmp}/nope.zarr: dataset does not exist"),
    ("file", ["{tmp}/plain.zarr"], "{tmp}/plain.zarr: not a zarr store (a store is a folder; this is a file)"),
    ("dp3", ["{tmp}/s.zarr", "--episodes", "99"], "episodes [99] not among the store's 2 committed episodes (0..1)"),
    ("dp3", ["{tmp}/s.zarr", "--episodes", "0", "-1"], "episodes [-1] not among"),
    (_corrupt_zattrs, ["{tmp}/s.zarr"], "{tmp}/s.zarr: not a readable zarr store (JSONDecodeError"),
    (_corrupt_chunk, ["{tmp}/s.zarr"], "{tmp}/s.zarr/data/state/0.0: is a damaged chunk of data/state"),
    (_decreasing, ["{tmp}/s.zarr"], "meta/episode_ends must increase strictly from > 0, got [7, 3]"),
    (_two_d_ends, ["{tmp}/s.zarr"], "meta/episode_ends must be 1-D (one end per episode), got shape (2, 1)"),
    ("ours7", ["{tmp}/s.zarr"], "says it is an afford-studio store (afford-studio-replay/1) but data/state is 7 wide"),
    ("dp3", ["{tmp}/s.zarr", "--out", "{tmp}/notes.txt"], "{tmp}/notes.txt: the output must be a .rrd file"),
    ("dp3", ["{tmp}/s.zarr", "--out", "{tmp}/mine.rrd"], "{tmp}/mine.rrd: exists and is not an earlier output"),
    ("dp3", ["{tmp}/s.zarr", "--out", "{tmp}/dir.rrd"], "{tmp}/dir.rrd: exists and is not a regular file"),
    ("dp3", ["{tmp}/s.zarr", "--out", "{tmp}/s.zarr/data/x.rrd"], "the output must not go inside the source store"),
    ("dp3", ["{tmp}/s.zarr", "--max-points", "0"], "--max-points: must be a positive count, got 0"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, make, args, message):
    s = tmp_path / "s.zarr"
    if make == "file":
        (tmp_path / "plain.zarr").write_text("not a store")
    elif make == "ours7":
        _dp3_store(s, state_dim=7, attrs={"format": "afford-studio-replay/1"})
    elif make is not None:
        _dp3_store(s)
        if callable(make):
            make(s)
    (tmp_path / "mine.rrd").write_text("my notes")
    (tmp_path / "dir.rrd").mkdir()
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    code, err = _run([a.format(tmp=tmp_path) for a in args], capsys)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("afford-studio dataset view: "), err
    assert message.format(tmp=tmp_path) in err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing written
    assert (tmp_path / "mine.rrd").read_text() == "my notes"


def test_foreign_seven_wide_state_views(tmp_path, capsys):
    """A store of another tool may have any widths: a 7-wide state is plotted as 7 series."""
    store = tmp_path / "x.zarr"
    _dp3_store(store, state_dim=7, channels=3)
    main(["dataset", "view", str(store), "--out", str(tmp_path / "x.rrd")])
    info = read_rrd(tmp_path / "x.rrd")
    assert "/" + f"{DEMO_ENTITY['state']}/6" in info and "/" + f"{DEMO_ENTITY['state']}/7" not in info
    # and an earlier recording is replaced
    main(["dataset", "view", str(store), "--out", str(tmp_path / "x.rrd"), "--episodes", "1"])
    assert "episodes [1], 5 frames" in capsys.readouterr().out.splitlines()[-1]
    steps, ep = read_scalars(tmp_path / "x.rrd", DEMO_ENTITY["episode"])
    assert list(steps) == [7] and list(ep) == [1.0]  # the new recording, not the old one


def _tiny_policy(store, out, variant, n_points):
    from afford_studio.policy.config import DP3_RECIPE, tiny_config
    from afford_studio.policy.train import train_policy

    extra = DP3_RECIPE if variant == "dp3" else {}
    cfg = tiny_config(variant, n_points=n_points, max_steps=2, checkpoint_every=2, batch_size=8, **extra)
    return train_policy(cfg, store, out, device="cpu", progress=False).policy_path


def _chunk_errors(rrd, kind, action, ends, n_action, width):
    """The per-chunk error recomputed from the logged predicted values and the recorded actions."""
    vals = np.stack([read_scalars(rrd, f"metrics/prediction/{kind}/{j}")[1] for j in range(width)], axis=1)
    steps = read_scalars(rrd, f"metrics/prediction/{kind}/0")[0]
    out = []
    for s, t in zip(np.concatenate([[0], ends[:-1]]), ends):
        for i in range(s, t, n_action):
            k = np.flatnonzero((steps >= i) & (steps < min(i + n_action, t)))
            out.append(np.linalg.norm(vals[k] - action[steps[k]], axis=1).mean())
    return np.array(out)


@pytest.mark.slow
def test_policy_predictions_against_the_recorded_actions(tmp_path, capsys):
    """--policy: at every chunk start the chunk (guided and unguided for afforddp) beside the recorded
    actions, each predicted value at the step it targets, and the logged per-chunk error is what those
    values give; a DP3-shaped store with a dp3 policy gets the plots without the robot's paths."""
    from tests.test_studio_demos import _store

    store = tmp_path / "d.zarr"
    _store(store, [12, 10])
    ckpt = _tiny_policy(store, tmp_path / "run", "afforddp", 64)
    rrd = tmp_path / "p.rrd"
    main(["dataset", "view", str(store), "--no-robot-model", "--policy", str(ckpt), "--out", str(rrd)])
    info = read_rrd(rrd)
    root = zarr.open_group(str(store), mode="r")
    action, ends = root["data/action"][:].astype(np.float64), root["meta/episode_ends"][:]
    chunks = 3 + 3  # n_action 4: starts 0, 4, 8 in both episodes
    for kind in ("recorded", "unguided", "guided", "guided_rows"):  # guided_rows: where guidance acted (may be none)
        assert info[f"/world/predictions/{kind}"].rows == chunks
    steps, _ = read_scalars(rrd, "metrics/prediction/guided/8")
    assert list(steps) == list(range(22))  # every step has the value its chunk predicted for it
    for kind in ("unguided", "guided"):
        s, err = read_scalars(rrd, f"metrics/prediction_error/{kind}")
        assert list(s) == [0, 4, 8, 12, 16, 20]
        np.testing.assert_allclose(err, _chunk_errors(rrd, kind, action, ends, 4, 9), rtol=1e-5)
    assert set(read_scalars(rrd, "metrics/prediction/guidance_active")[1]) <= {0.0, 1.0}
    # the same seed gives the same chunks
    main(["dataset", "view", str(store), "--no-robot-model", "--policy", str(ckpt), "--out", str(tmp_path / "q.rrd")])
    np.testing.assert_array_equal(read_scalars(tmp_path / "q.rrd", "metrics/prediction_error/guided")[1],
                                  read_scalars(rrd, "metrics/prediction_error/guided")[1])

    dp3 = tmp_path / "dp3.zarr"
    arrays = _dp3_store(dp3, lengths=(20, 18))
    ckpt3 = _tiny_policy(dp3, tmp_path / "run3", "dp3", 20)
    main(["dataset", "view", str(dp3), "--policy", str(ckpt3), "--out", str(tmp_path / "d3.rrd")])
    info = read_rrd(tmp_path / "d3.rrd")
    assert not any(k.startswith("/world/predictions") or "/guided/" in k for k in info)
    s, err = read_scalars(tmp_path / "d3.rrd", "metrics/prediction_error/unguided")
    assert list(s) == list(range(0, 20, 4)) + list(range(20, 38, 4))
    np.testing.assert_allclose(err, _chunk_errors(tmp_path / "d3.rrd", "unguided", arrays["action"].astype(np.float64),
                                                  np.array([20, 38]), 4, 4), rtol=1e-5)
    capsys.readouterr()
    # a policy that does not fit the store: one line, nothing written
    code, err = _run([str(dp3), "--policy", str(ckpt), "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and "holds state 9 / action 4 wide data; the policy was trained on 16 / 9" in err
    code, err = _run([str(dp3), "--policy", str(tmp_path / "none.safetensors"), "--out", str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "none.safetensors" in err
    assert not (tmp_path / "x.rrd").exists()

"""rerun recordings of rollouts: written through a private RecordingStream, read back with rerun's own
reader (``rerun.chunk.RrdReader``), served by rerun's bundled web viewer on loopback only."""

from __future__ import annotations

import os
import socket
import threading
import urllib.request

import numpy as np
import pytest

from afford_studio.eval.episode import PolicySource, RunOptions
from afford_studio.eval.rerun_log import ENTITY, RerunWebViewer, RolloutLogger, read_rrd, read_scalars
from afford_studio.eval.runner import make_specs, run_episode
from afford_studio.sim.scene import render_available

ROBOT_JOINTS = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]


def _ep(path):
    return "/" + path


@pytest.fixture(scope="module")
def rollout(tmp_path_factory):
    """A short oracle rollout (24 control steps = 3 chunks) written to an .rrd, with camera if available."""
    out = tmp_path_factory.mktemp("rrd") / "ep.rrd"
    spec = make_specs("PullDrawer", "seen_instance", "easy", 1, seed=1, affordance="gt", max_steps=24)[0]
    r = run_episode(spec, PolicySource(kind="oracle"), RunOptions(rrd=str(out)))
    assert r.error is None, r.error
    return r, out


def test_rollout_rrd_reads_back(rollout):
    r, path = rollout
    assert r.rrd == str(path) and path.stat().st_size > 10_000
    info = read_rrd(path)
    steps = r.steps + 1  # initial state + one per control step
    # the robot: rerun's URDF importer (static meshes) and one animated transform per moving joint per step
    assert any(e.startswith("/world/robot/") and "Asset3D:blob" in i.components for e, i in info.items()), "no robot meshes"
    for j in ROBOT_JOINTS:
        e = info[_ep(f"{ENTITY['joints']}/{j}")]
        assert e.rows == steps and "Transform3D:child_frame" in e.components
    # the object: URDF geometry (static) and its joints over time
    assert any(e.startswith("/world/object/") and "_geometries/" in e for e in info), "no object geometry"
    obj_joints = [e for e in info if e.startswith("/" + ENTITY["object_joints"] + "/")]
    assert obj_joints and all(info[e].rows == steps for e in obj_joints)
    for i in range(9):
        assert info[_ep(f"{ENTITY['joint_scalars']}/{i}")].rows == steps
    # the part's opening and the success flag over time
    for key in ("opening", "success", "grasped"):
        assert info[_ep(ENTITY[key])].rows == steps and "Scalars:scalars" in info[_ep(ENTITY[key])].components
    s, v = read_scalars(path, ENTITY["opening"])
    assert list(s) == list(range(steps))
    np.testing.assert_allclose(v, r.opening, atol=1e-6)
    # one predicted chunk per policy call, as a TCP path, and whether guidance acted on it
    assert info[_ep(ENTITY["chunk"])].rows == r.n_chunks == 3
    assert "LineStrips3D:strips" in info[_ep(ENTITY["chunk"])].components
    assert info[_ep(ENTITY["guidance"])].rows == r.n_chunks
    assert info[_ep(ENTITY["point_cloud"])].rows == r.n_chunks
    # ground-truth affordance (static), spec text, TCP
    assert info[_ep(ENTITY["gt_contact"])].static_rows == 1
    assert info[_ep(ENTITY["gt_trajectory"])].static_rows == 1
    assert info[_ep(ENTITY["info"])].static_rows == 1
    assert info[_ep(ENTITY["tcp"])].rows == steps
    assert {"step", "sim_time"} <= info[_ep(ENTITY["opening"])].timelines
    if render_available()[0]:  # camera RGB + depth at the first frame and at every chunk after it
        assert info[_ep(ENTITY["rgb"])].rows == 3 and "EncodedImage:blob" in info[_ep(ENTITY["rgb"])].components
        assert info[_ep(ENTITY["depth"])].rows == 3
        assert "Pinhole:image_from_camera" in info[_ep(ENTITY["camera"])].components


def test_concurrent_loggers_in_threads_do_not_mix(tmp_path):
    """Each logger owns a RecordingStream: two threads writing at once produce two clean files."""
    paths = [tmp_path / "a.rrd", tmp_path / "b.rrd"]

    def write(path, n, value):
        with RolloutLogger(path, robot_model=False) as lg:
            for i in range(n):
                lg.set_step(i)
                lg.log_status(value, False)
                lg.log_chunk(np.full((4, 3), value), guidance_active=bool(i % 2))

    ts = [threading.Thread(target=write, args=(p, n, v)) for p, n, v in zip(paths, (30, 45), (1.0, 2.0))]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for p, n, v in zip(paths, (30, 45), (1.0, 2.0)):
        s, vals = read_scalars(p, ENTITY["opening"])
        assert len(s) == n and np.all(vals == v)
        info = read_rrd(p)
        assert info[_ep(ENTITY["chunk"])].rows == n
        assert not any("/world/robot/" in e for e in info)


def test_web_viewer_serves_on_loopback_and_stops(rollout):
    _, path = rollout
    viewer = RerunWebViewer(path)  # runs `rerun analytics disable` first
    url = viewer.start(timeout_s=60)
    try:
        assert url.startswith(f"http://127.0.0.1:{viewer.web_port}/") and "proxy" in url
        with urllib.request.urlopen(f"http://127.0.0.1:{viewer.web_port}/", timeout=10) as resp:
            assert resp.status == 200
        # bound to loopback only: the machine's other address does not answer
        others = [a for a in _non_loopback_ipv4()]
        for ip in others[:1]:
            with pytest.raises(OSError):
                socket.create_connection((ip, viewer.web_port), timeout=1).close()
        pid = viewer.proc.pid
    finally:
        viewer.stop()
    assert viewer.proc is None
    assert not _alive(pid), "rerun binary still running after stop()"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def _non_loopback_ipv4() -> list[str]:
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("10.255.255.255", 1))  # no packet is sent; picks the outgoing interface address
        ip = s.getsockname()[0]
        s.close()
        return [ip] if not ip.startswith("127.") else []
    except OSError:
        return []


def _chunks(path) -> int:
    from rerun.chunk import RrdReader

    return sum(1 for _ in RrdReader(str(path)).stream().to_chunks())


def test_rrd_is_compacted_after_writing(tmp_path):
    """close() runs rerun's own `rerun rrd optimize`: fewer chunks, the same rows."""
    def write(path, optimize):
        lg = RolloutLogger(path, robot_model=False, optimize=optimize)
        for i in range(150):
            lg.set_step(i)
            lg.log_status(0.001 * i, i > 100)
            lg.log_robot(np.full(9, 0.01 * i), tcp=np.array([0.5, 0.0, 0.01 * i]))
            if i % 10 == 0:
                lg.rec.flush()  # as a slow rollout does: the SDK's batcher cuts small chunks
        lg.close()
        return lg

    raw, opt = tmp_path / "raw.rrd", tmp_path / "opt.rrd"
    assert write(raw, False).optimized is None
    assert write(opt, True).optimized is True
    assert _chunks(raw) > 100 and _chunks(opt) <= len(read_rrd(opt))  # one chunk per entity after compaction
    for key in ("opening", "success"):
        s0, v0 = read_scalars(raw, ENTITY[key])
        s1, v1 = read_scalars(opt, ENTITY[key])
        assert list(s0) == list(s1) == list(range(150)) and np.array_equal(v0, v1)
    assert read_rrd(opt)["/" + ENTITY["tcp"]].rows == 150
    assert not list(tmp_path.glob(".*tmp*"))  # no temp file left


def test_importing_rerun_log_has_no_side_effects():
    import subprocess
    import sys

    code = ("import os, sys; os.environ.pop('RERUN_ANALYTICS', None); import afford_studio.eval.rerun_log; "
            "print('RERUN_ANALYTICS' in os.environ, 'rerun' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_dataset_view_recording(tmp_path, capsys):
    """`afford-studio dataset view`: every frame's cloud and robot, the TCP path per episode, the actions as
    a path, the demonstrated affordance and the gripper, on the step and episode_step timelines."""
    import zarr

    from afford_studio.cli import main
    from afford_studio.eval.rerun_log_demos import DEMO_ENTITY, record_demos
    from tests.test_studio_demos import _store

    store = tmp_path / "d.zarr"
    _store(store, [6, 9, 5])
    rec = record_demos(store, tmp_path / "d.rrd", episodes=[0, 2], robot_model=False)
    assert rec.episodes == [0, 2] and rec.frames == 11 and rec.optimized
    info = read_rrd(rec.rrd)
    assert info[_ep(ENTITY["point_cloud"])].rows == 11 and info[_ep(ENTITY["tcp"])].rows == 11
    assert info[_ep(DEMO_ENTITY["action_path"])].rows == 2 and info[_ep(ENTITY["contact"])].rows == 2
    assert info[_ep(ENTITY["trajectory"])].rows == 2 and info[_ep(ENTITY["info"])].rows == 2
    assert {"step", "episode_step"} <= info[_ep(ENTITY["point_cloud"])].timelines
    s, g = read_scalars(rec.rrd, DEMO_ENTITY["gripper"])
    state = zarr.open_group(str(store), mode="r")["data/state"][:]
    assert list(s) == list(range(6)) + list(range(15, 20))  # global frame index of episodes 0 and 2
    np.testing.assert_allclose(g, state[s, 7] + state[s, 8], atol=1e-6)
    from afford_studio.errors import DatasetError

    with pytest.raises(DatasetError, match="not among"):
        record_demos(store, tmp_path / "x.rrd", episodes=[7])
    main(["dataset", "view", str(store), "--episodes", "1", "--no-robot-model"])
    assert "episodes [1], 9 frames" in capsys.readouterr().out and (tmp_path / "d.rrd").is_file()

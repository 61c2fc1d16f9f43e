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

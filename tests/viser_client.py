"""A browserless viser client for in-process studio tests: connect over a websocket, send GUI updates,
button clicks and scene clicks as the browser would (msgpack messages, ``viser-v<version>`` subprotocol)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter

import msgpack
import viser
from websockets.sync.client import connect


def _create_types() -> frozenset[str]:
    """Names of viser's scene-node create messages (every subclass of its create-message base)."""
    from viser import _messages

    out, todo = set(), [_messages._CreateSceneNodeMessage]
    while todo:
        for sub in todo.pop().__subclasses__():
            out.add(sub.__name__)
            todo.append(sub)
    return frozenset(out)


CREATE_TYPES = _create_types()


class ClientScene:
    """The scene tree as the browser holds it, rebuilt from the messages received, in wire order and with
    the client's rules: a create adds (or supersedes, keeping its visibility) the node, a remove drops only
    the named node (the server sends one per descendant; the client does not cascade), a visibility message
    sets it. ``nodes``: name -> {"type", "visible", "n_points" (point clouds), "n_vertices" (meshes), "n_bytes"
    (glTF models)}."""

    def __init__(self):
        self.nodes: dict[str, dict] = {}
        self.lock = threading.Lock()

    @staticmethod
    def _rows(blob, lengths) -> int | None:
        """Rows of 3 values in a binary placeholder (``{"__binary_index", "dtype"}``) or inline bytes."""
        import numpy as np

        if isinstance(blob, dict) and "__binary_index" in blob:
            i = int(blob["__binary_index"])
            return int(lengths[i]) // (3 * np.dtype(blob.get("dtype", "<f4")).itemsize) if i < len(lengths) else None
        if isinstance(blob, (bytes, bytearray)):
            return len(blob) // 12
        return None

    def apply(self, m: dict, lengths=()) -> None:
        t, name = m.get("type"), m.get("name")
        if not isinstance(name, str):
            return
        with self.lock:
            if t in CREATE_TYPES:
                props = m.get("props") or {}
                node = {"type": t, "visible": self.nodes.get(name, {}).get("visible", True)}
                for key, field in (("n_points", "points"), ("n_vertices", "vertices")):
                    if field in props:
                        node[key] = self._rows(props[field], lengths)
                glb = props.get("glb_data")
                if isinstance(glb, dict) and "__binary_index" in glb and int(glb["__binary_index"]) < len(lengths):
                    node["n_bytes"] = int(lengths[int(glb["__binary_index"])])  # a glTF model's size
                elif isinstance(glb, (bytes, bytearray)):
                    node["n_bytes"] = len(glb)
                self.nodes[name] = node
            elif t == "RemoveSceneNodeMessage":
                self.nodes.pop(name, None)
            elif t == "SetSceneNodeVisibilityMessage" and name in self.nodes:
                self.nodes[name]["visible"] = bool(m.get("visible"))

    def under(self, prefix: str) -> dict[str, dict]:
        """Nodes at ``prefix`` or below it."""
        with self.lock:
            return {k: dict(v) for k, v in self.nodes.items() if k == prefix or k.startswith(prefix.rstrip("/") + "/")}

    def shown(self, name: str) -> bool:
        """The node exists and it and every ancestor present are visible (what the browser renders)."""
        with self.lock:
            if name not in self.nodes:
                return False
            parts = name.split("/")
            for i in range(2, len(parts) + 1):
                n = self.nodes.get("/".join(parts[:i]))
                if n is not None and not n["visible"]:
                    return False
            return True


class FakeBrowser:
    def __init__(self, port: int):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.frames = 0
        self.counts: Counter = Counter()  # message type -> number received
        self.scene = ClientScene()  # the 3D scene as this browser holds it
        self.downloads: dict[str, dict] = {}  # transfer uuid -> {"filename", "size", "parts": {index: bytes}}
        self._stop = False
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        # The server creates no camera (and no click callback target) before the first camera message.
        self.send("ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.6, -1.6, 1.4), fov=1.0, near=0.01,
                  far=100.0, image_height=480, image_width=640, look_at=(0.6, 0.0, 0.4), up_direction=(0.0, 0.0, 1.0))

    def _drain(self):
        try:
            while not self._stop:
                raw = self.ws.recv()
                self.frames += 1
                self._count(raw)
        except Exception:
            pass

    def _count(self, raw) -> None:
        """Count the messages of one websocket frame (8-byte inner length, 8-byte zstd length, zstd msgpack)."""
        if not isinstance(raw, (bytes, bytearray)) or len(raw) < 16:
            return
        try:
            import zstandard

            n = int.from_bytes(raw[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(bytes(raw[16:16 + n]), max_output_size=1 << 30)
            bundle = msgpack.unpackb(inner, raw=False)
            lengths = bundle.get("binaryBufferLengths") or ()
            for m in bundle.get("messages", ()):
                self.counts[m.get("type", "?")] += 1
                self.scene.apply(m, lengths)
                self._file(m, raw, 16 + n, lengths)
        except Exception:
            self.counts["<undecoded>"] += 1

    def _file(self, m: dict, raw, offset: int, lengths) -> None:
        """Keep a file download's start and parts (``downloaded`` puts them together); a part's content is
        inline bytes or a binary placeholder into the frame's 8-byte aligned buffers after ``offset``."""
        t = m.get("type")
        if t == "FileTransferStartDownload":
            self.downloads[m["transfer_uuid"]] = {"filename": m["filename"], "size": m["size_bytes"],
                                                  "count": m["part_count"], "parts": {}}
        elif t == "FileTransferPart" and m.get("transfer_uuid") in self.downloads:
            c = m.get("content")
            if isinstance(c, dict) and "__binary_index" in c:
                pos = offset
                for i, size in enumerate(lengths):
                    pos += (8 - pos % 8) % 8
                    if i == int(c["__binary_index"]):
                        c = bytes(raw[pos:pos + int(size)])
                        break
                    pos += int(size)
            self.downloads[m["transfer_uuid"]]["parts"][int(m["part_index"])] = bytes(c)

    def downloaded(self, filename: str) -> bytes | None:
        """The contents of the last complete download named ``filename`` (None until all parts arrived)."""
        for d in reversed(list(self.downloads.values())):
            if d["filename"] == filename and len(d["parts"]) == d["count"]:
                data = b"".join(d["parts"][i] for i in range(d["count"]))
                return data if len(data) == d["size"] else None
        return None

    def scene_messages(self) -> int:
        """Messages received so far that change the 3D scene (not GUI, notifications or theme)."""
        return sum(v for k, v in self.counts.items() if not (k.startswith("Gui") or "Notification" in k or "Theme" in k
                                                            or k == "<undecoded>"))

    def send(self, type_: str, **fields) -> None:
        self.ws.send(msgpack.packb({"type": type_, **fields}, use_bin_type=True))

    def set_value(self, handle, value) -> None:
        self.send("GuiUpdateMessage", uuid=handle._impl.uuid, updates={"value": value})

    def click(self, button) -> None:
        self.send("GuiUpdateMessage", uuid=button._impl.uuid, updates={"value": True})

    def click_scene(self, origin, direction) -> None:
        self.send("ScenePointerMessage", event_type="click", ray_origin=tuple(map(float, origin)),
                  ray_direction=tuple(map(float, direction)), screen_pos=((0.5, 0.5),), modifier=None)

    def click_node(self, name: str, owner: int, origin, direction) -> None:
        """A click on scene node ``name`` of client ``owner`` (its client id), as the browser reports it."""
        self.send("SceneNodeClickMessage", name=name, instance_index=None, ray_origin=tuple(map(float, origin)),
                  ray_direction=tuple(map(float, direction)), screen_pos=(0.5, 0.5), modifier=None, owner=str(owner))

    def drag_gizmo(self, name: str, owner: int, position, wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Drag transform controls ``name`` to ``position``: drag start, one update, drag end."""
        self.send("TransformControlsDragStartMessage", name=name, owner=str(owner))
        self.send("TransformControlsUpdateMessage", name=name, wxyz=tuple(map(float, wxyz)),
                  position=tuple(map(float, position)), owner=str(owner))
        self.send("TransformControlsDragEndMessage", name=name, owner=str(owner))

    def close(self) -> None:
        self._stop = True
        self.ws.close()


def settle(b, quiet_s: float = 0.4, timeout: float = 10.0) -> None:
    """Wait until browser ``b`` has received no message for ``quiet_s`` (an action's messages have all
    arrived), at most ``timeout`` seconds."""
    t0, last, since = time.time(), b.frames, time.time()
    while time.time() - t0 < timeout:
        time.sleep(0.05)
        if b.frames != last:
            last, since = b.frames, time.time()
        elif time.time() - since >= quiet_s:
            return


def wait_until(cond, timeout: float = 60.0, what: str = "condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


@contextlib.contextmanager
def studio_tab_for(workspace, sessions_dir, **config):
    """A studio on a free port with one connected fake browser tab: yields (studio, browser, tab context,
    tab panels); ``config``: further ``StudioConfig`` fields (autosave_s, live_fps, ...)."""
    from web_panels.app import Studio
    from web_panels.context import StudioConfig

    st = Studio(StudioConfig(port=0, workspace=workspace, sessions_dir=sessions_dir, **config),
                default_scene=workspace / "scenes" / "demo")
    b = FakeBrowser(st.server.get_port())
    try:
        cid = wait_until(lambda: sorted(st.tabs), what="tab")[0]
        yield st, b, st.wait_for_tab(cid), st.panels[cid]
    finally:
        b.close()
        st.stop()

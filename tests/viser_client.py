"""A browserless viser client for in-process studio tests: connect over a websocket, send GUI updates,
button clicks and scene clicks as the browser would (msgpack messages, ``viser-v<version>`` subprotocol)."""

from __future__ import annotations

import threading
import time

import msgpack
import viser
from websockets.sync.client import connect


class FakeBrowser:
    def __init__(self, port: int):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.frames = 0
        self._stop = False
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        # The server creates no camera (and no click callback target) before the first camera message.
        self.send("ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.6, -1.6, 1.4), fov=1.0, near=0.01,
                  far=100.0, image_height=480, image_width=640, look_at=(0.6, 0.0, 0.4), up_direction=(0.0, 0.0, 1.0))

    def _drain(self):
        try:
            while not self._stop:
                self.ws.recv()
                self.frames += 1
        except Exception:
            pass

    def send(self, type_: str, **fields) -> None:
        self.ws.send(msgpack.packb({"type": type_, **fields}, use_bin_type=True))

    def set_value(self, handle, value) -> None:
        self.send("GuiUpdateMessage", uuid=handle._impl.uuid, updates={"value": value})

    def click(self, button) -> None:
        self.send("GuiUpdateMessage", uuid=button._impl.uuid, updates={"value": True})

    def click_scene(self, origin, direction) -> None:
        self.send("ScenePointerMessage", event_type="click", ray_origin=tuple(map(float, origin)),
                  ray_direction=tuple(map(float, direction)), screen_pos=((0.5, 0.5),), modifier=None)

    def close(self) -> None:
        self._stop = True
        self.ws.close()


def wait_until(cond, timeout: float = 60.0, what: str = "condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")

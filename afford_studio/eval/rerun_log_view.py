"""The rerun binary as a tool: its web viewer serving one ``.rrd`` on loopback (``RerunWebViewer``, a child
process in its own process group) and its chunk compaction (``optimize_rrd``, ``rerun rrd optimize``).

``quiet_rerun()`` turns rerun's analytics off for this process (the ``RERUN_ANALYTICS`` environment
variable) and is called by every function here that starts rerun, never at import.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)


def quiet_rerun():
    """Analytics off for the rerun SDK and the binaries we start; returns the ``rerun`` module."""
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    import rerun

    return rerun


def rerun_binary() -> str:
    """The real rerun executable inside the rerun-sdk wheel (the ``rerun`` console script only wraps it)."""
    import rerun_cli

    exe = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun" + (".exe" if sys.platform.startswith("win") else ""))
    if not os.path.isfile(exe):
        raise FileNotFoundError(f"rerun binary not found at {exe}; is rerun-sdk installed?")
    return exe


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def disable_rerun_analytics() -> None:
    """``rerun analytics disable`` (writes rerun's own config once; the viewer binary reads only that)."""
    try:
        subprocess.run([rerun_binary(), "analytics", "disable"], check=False, capture_output=True, timeout=30)
    except Exception:
        pass


class RerunWebViewer:
    """rerun's bundled web viewer serving one ``.rrd`` on ``bind`` (loopback by default), as a child process.

    The child is the rerun binary itself (not the console-script wrapper), started in its own process group;
    ``stop()`` terminates that group, so nothing outlives us."""

    def __init__(self, rrd: str | os.PathLike, *, bind: str = "127.0.0.1", web_port: int = 0, grpc_port: int = 0,
                 analytics_off: bool = True):
        self.rrd = str(rrd)
        if not os.path.isfile(self.rrd):
            raise FileNotFoundError(f"{self.rrd}: no such .rrd file")
        self.bind = bind
        self.web_port = web_port or free_port(bind if bind not in ("0.0.0.0", "::") else "127.0.0.1")
        self.grpc_port = grpc_port or free_port(bind if bind not in ("0.0.0.0", "::") else "127.0.0.1")
        self.analytics_off = analytics_off
        self.proc: subprocess.Popen | None = None
        self.log_path: str | None = None

    @property
    def host(self) -> str:
        return "127.0.0.1" if self.bind in ("0.0.0.0", "::") else self.bind

    @property
    def url(self) -> str:
        from urllib.parse import quote

        proxy = f"rerun+http://{self.host}:{self.grpc_port}/proxy"
        return f"http://{self.host}:{self.web_port}/?url={quote(proxy, safe='')}"

    def start(self, timeout_s: float = 30.0) -> str:
        if self.analytics_off:
            disable_rerun_analytics()
        import tempfile

        env = dict(os.environ, RERUN_ANALYTICS="0")
        fd, self.log_path = tempfile.mkstemp(prefix="rerun_viewer_", suffix=".log")
        cmd = [rerun_binary(), "--serve-web", "--bind", self.bind, "--web-viewer-port", str(self.web_port),
               "--port", str(self.grpc_port), self.rrd]
        self.proc = subprocess.Popen(cmd, stdout=fd, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        os.close(fd)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"rerun viewer exited with {self.proc.returncode}: {self.log_text()[-2000:]}")
            try:
                with socket.create_connection((self.host, self.web_port), timeout=0.5):
                    return self.url
            except OSError:
                time.sleep(0.2)
        self.stop()
        raise TimeoutError(f"rerun web viewer did not listen on {self.host}:{self.web_port} within {timeout_s} s")

    def serve(self, seconds: float = 0.0) -> None:
        """Start, print the URL, and keep serving until ``seconds`` pass (0: until Ctrl+C or the viewer exits)."""
        try:
            print(f"rerun web viewer: {self.start()}", flush=True)
            t0 = time.monotonic()
            while seconds <= 0 or time.monotonic() - t0 < seconds:
                if self.proc is None or self.proc.poll() is not None:
                    print("rerun viewer exited", file=sys.stderr)
                    break
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
            print("viewer stopped", flush=True)

    def log_text(self) -> str:
        try:
            return Path(self.log_path).read_text(errors="replace") if self.log_path else ""
        except OSError:
            return ""

    def stop(self) -> None:
        p, self.proc = self.proc, None
        if p is None:
            return
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=10)
        if self.log_path:
            try:
                os.unlink(self.log_path)
            except OSError:
                pass
            self.log_path = None

    def __enter__(self) -> "RerunWebViewer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()




def optimize_rrd(path: str | os.PathLike, timeout_s: float = 120.0) -> bool:
    """Compact the chunks of a finished ``.rrd`` in place with ``rerun rrd optimize`` (written to a temp file
    in the same folder, then renamed over the original). Returns False, keeping the file as written, when
    the binary is missing or fails (the recording stays valid, only larger)."""
    src = Path(path)
    tmp = src.with_name(f".{src.name}.{os.getpid()}.optimize.tmp")
    try:
        env = dict(os.environ, RERUN_ANALYTICS="0")
        r = subprocess.run([rerun_binary(), "rrd", "optimize", str(src), "-o", str(tmp)], capture_output=True,
                           text=True, timeout=timeout_s, env=env)
        if r.returncode != 0 or not tmp.is_file() or tmp.stat().st_size == 0:
            log.warning("rerun rrd optimize %s failed (%s): %s", src, r.returncode, (r.stderr or "")[-500:])
            return False
        os.replace(tmp, src)
        return True
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.warning("rerun rrd optimize %s failed: %s", src, exc)
        return False
    finally:
        tmp.unlink(missing_ok=True)

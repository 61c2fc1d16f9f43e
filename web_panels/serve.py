"""``afford-studio serve``: start the studio on its embedded default workspace."""

from __future__ import annotations

from pathlib import Path


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def studio_urls(host: str, port: int) -> list[str]:
    """The URLs the studio answers at: a wildcard bind (0.0.0.0, ::) is reachable locally and at this
    machine's name; any other host only at itself."""
    if host in ("0.0.0.0", "::", ""):
        import socket

        return [f"http://127.0.0.1:{port}", f"http://{socket.gethostname() or 'localhost'}:{port} (all interfaces)"]
    return [f"http://{'[' + host + ']' if ':' in host else host}:{port}"]


def check_address(host: str, port: int) -> None:
    """Refuse, before anything starts, a port outside 1-65535 or a host that does not resolve: the web
    server's own thread would die with a traceback and leave the command hanging."""
    import socket

    from afford_studio.errors import UsageError

    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise UsageError("--port", f"must be an integer in [1, 65535], got {port!r}")
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError) as exc:
        raise UsageError("--host", f"{host!r} cannot be bound ({exc})") from None


def serve(host: str = "127.0.0.1", port: int = 8080, workspace: Path | None = None, scene: Path | None = None,
          prepare: bool = True) -> None:
    """Start the afford-studio web app (viser) on the demo workspace.

    Args:
        host: address to bind; 127.0.0.1 unless you mean to expose it.
        port: HTTP/websocket port.
        workspace: workspace folder (memory, scenes, checkpoints, runs); default <repo>/workspace.
        scene: scene folder to open in every new tab; default the demo scene.
        prepare: build the demo memory/scene/checkpoints first when missing.
    """
    from afford_studio.workspace import DEFAULT_WORKSPACE, prepare_workspace
    from web_panels.app import Studio, serve_forever
    from web_panels.context import StudioConfig

    check_address(host, port)
    if host not in LOOPBACK:
        import sys

        print(f"warning: --host {host} exposes the studio (which reads and writes the workspace) to other "
              "machines on the network; use 127.0.0.1 unless you mean that", file=sys.stderr)
    root = Path(workspace) if workspace else DEFAULT_WORKSPACE
    demo = None
    if prepare:
        ws = prepare_workspace(root)
        demo = ws.demo_scene
    cfg = StudioConfig(host=host, port=port, workspace=root)  # sessions belong to the workspace: <root>/sessions
    studio = Studio(cfg, default_scene=Path(scene) if scene else demo)
    serve_forever(studio)

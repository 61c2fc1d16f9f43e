"""``afford-studio serve``: start the studio on its embedded default workspace."""

from __future__ import annotations

from pathlib import Path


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

    root = Path(workspace) if workspace else DEFAULT_WORKSPACE
    demo = None
    if prepare:
        ws = prepare_workspace(root)
        demo = ws.demo_scene
    cfg = StudioConfig(host=host, port=port, workspace=root)
    studio = Studio(cfg, default_scene=Path(scene) if scene else demo)
    serve_forever(studio)

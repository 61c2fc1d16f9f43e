"""The afford-studio web app: viser panels over the afford_studio library (one module per panel)."""

"""afford-studio: AffordDP (diffusion policy with transferable affordance) and its tooling.

Layers, bottom to top: robot, perception -> sim, assets -> data -> affordance -> policy -> eval -> cli.
Nothing here imports ``web_panels``.
"""

__version__ = "0.1.0"

"""Which policy variants share a network, and what each variant does at inference (no torch import).

Four variants (``afford_studio.policy.config.VARIANTS``), three networks: ``afforddp`` and
``contact_traj`` are one network (contact point + trajectory conditioning) that differs only at inference,
guided (``afforddp``, the paper's "+ guidance") or not (``contact_traj``, the paper's "+ trajectory"
ablation row: the same eta = 1 sampler with guidance disabled, so with one seed the two rows draw the same
noise and differ only where guidance acts — a paired comparison). So one trained checkpoint serves both rows, an ``afforddp`` folder can be
evaluated as ``contact_traj`` and the other way round, and neither needs a training run of its own.
"""

from __future__ import annotations

NETWORK = {"afforddp": "contact_traj", "contact_traj": "contact_traj", "contact": "contact", "dp3": "dp3"}
"""variant -> the network it runs (the name of the conditioning it was trained with)."""

DEFAULT_GUIDANCE = {"afforddp": "on", "contact_traj": "off"}
"""variant -> its guidance at inference when not overridden ("on" = the DSG sampler; "off" = the same eta = 1
sampler with guidance disabled; others "none" = eta = 0 DDIM)."""


def network_of(variant: str) -> str:
    """The network a variant runs; unknown names are their own network."""
    return NETWORK.get(variant, variant)


def same_network(a: str, b: str) -> bool:
    """Whether a checkpoint trained as variant ``a`` can be run as variant ``b``."""
    return network_of(a) == network_of(b)


def sharing_network(variant: str) -> list[str]:
    """``variant`` first, then every other variant that runs the same network (folder names to look for)."""
    return [variant] + [v for v in NETWORK if v != variant and same_network(v, variant)]


def default_guidance(variant: str) -> str:
    """``"on"`` for afforddp, ``"off"`` for contact_traj, ``"none"`` (eta = 0 DDIM) for the others."""
    return DEFAULT_GUIDANCE.get(variant, "none")


def uses_affordance(variant: str) -> bool:
    """Whether the variant's network is conditioned on an affordance (all but dp3)."""
    return variant != "dp3"

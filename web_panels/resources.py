"""Factories of the shared heavy objects (memory, transfer pipeline, policies), created once per server."""

from __future__ import annotations

from web_panels.context import Resources


def memory(res: Resources):
    from afford_studio.affordance.memory import AffordanceMemory

    return res.get("memory", lambda: AffordanceMemory(res.config.memory_dir))


def pipeline(res: Resources):
    from afford_studio.affordance.pipeline import TransferPipeline

    return res.get("pipeline", lambda: TransferPipeline(memory(res)))


def checkpoint_dir(res: Resources, task: str):
    return res.config.checkpoints_dir / task


def policy(res: Resources, task: str):
    """The task's policy from ``<workspace>/checkpoints/<task>`` (loaded once, EMA weights), set up as the
    rollouts run it (``eval.controllers.load_checkpoint``: the handle roll of a contact-frame policy on)."""
    from afford_studio.eval.controllers import load_checkpoint

    d = checkpoint_dir(res, task)
    if not d.exists():
        raise FileNotFoundError(f"{d}: no policy checkpoint for {task} (train one with `afford-studio train` "
                                f"or run `afford-studio prepare`)")
    return res.get(f"policy:{task}", lambda: load_checkpoint(str(d), "cpu", "auto"))

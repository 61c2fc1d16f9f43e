"""Layouts as strategy objects: the frames and action spaces own their transforms and sizes, one registry of
named layouts gives the CLI choices, preset validation and the benchmark's list."""

from __future__ import annotations

import typing

import pytest
import torch

from afford_studio.policy import commands
from afford_studio.policy.config import preset
from afford_studio.policy.layout import (
    ACTION_SPACES, ALIGNED_STATE_DIM, CONTACT_STATE_DIM, FRAMES, WORLD_CUES_DIM, ContactFrame, Layout, register_frame,
)
from afford_studio.policy.layouts import LAYOUT_NAMES, LAYOUTS, NamedLayout, get_layout, register_layout


def test_named_layouts_drive_the_cli_and_the_preset():
    assert LAYOUT_NAMES == ("paper", "centric", "aligned", "aligned_up", "aligned_world", "path_up")
    hints = typing.get_type_hints(commands.train)
    assert typing.get_args(hints["layout"]) == LAYOUT_NAMES
    assert typing.get_args(typing.get_args(typing.get_type_hints(commands.bench_policy)["layouts"])[0]) == LAYOUT_NAMES
    for name, nl in LAYOUTS.items():
        cfg = preset("cpu", "afforddp", layout=name)
        assert (cfg.frame, cfg.action_space, cfg.crop_radius, cfg.world_cues) == (nl.frame, nl.action_space,
                                                                                  nl.crop_radius, nl.world_cues)
        assert nl.frame in FRAMES and nl.action_space in ACTION_SPACES
    with pytest.raises(ValueError, match=r"unknown layout 'sideways'; choose one of \('paper', 'centric'"):
        get_layout("sideways")
    with pytest.raises(ValueError, match="layout 'paper' is already registered"):
        register_layout(NamedLayout("paper", "world", "joint"))


def test_frames_and_action_spaces_own_their_sizes():
    assert Layout().state_dim == 16 and Layout().action_dim == 9
    assert Layout("contact", "tcp").state_dim == CONTACT_STATE_DIM and Layout("contact", "tcp").action_dim == 10
    for cues, n in WORLD_CUES_DIM.items():
        assert Layout("aligned", "tcp", world_cues=cues).state_dim == ALIGNED_STATE_DIM + n
    assert [f.relative for f in FRAMES.values()] == [False, True, True]
    assert [s.tcp_targets for s in ACTION_SPACES.values()] == [False, True, True]
    assert Layout("aligned", "path").action_dim == 11
    with pytest.raises(ValueError, match="frame 'contact' is already registered"):
        register_frame(ContactFrame())


def test_a_new_frame_is_one_registered_class():
    class Mirrored(ContactFrame):
        """The contact frame mirrored in y (a test frame)."""

        name = "mirrored_test"

        def points(self, pc, contact, rot, crop_radius, n_points):
            return super().points(pc, contact, rot, crop_radius, n_points) * torch.tensor([1.0, -1.0, 1.0])

    register_frame(Mirrored())
    try:
        lay = Layout("mirrored_test", "tcp", None, 4)
        pc = torch.arange(24, dtype=torch.float32).reshape(1, 8, 3)
        c = torch.tensor([[1.0, 1.0, 1.0]])
        assert torch.equal(lay.points(pc, c), (pc[:, :4] - c[:, None]) * torch.tensor([1.0, -1.0, 1.0]))
        assert lay.state_dim == CONTACT_STATE_DIM and lay.relative
        preset("cpu", "afforddp").replace(frame="mirrored_test", action_space="tcp").validate()
    finally:
        del FRAMES["mirrored_test"]
    with pytest.raises(ValueError, match=r"frame must be one of \('world', 'contact', 'aligned'\), got 'mirrored_test'"):
        preset("cpu", "afforddp").replace(frame="mirrored_test").validate()

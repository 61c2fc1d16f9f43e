"""CLI commands of the evaluation layer: ``eval``, ``replay``, ``spatial-map`` (``eval-suite``: eval/suite.py)."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from afford_studio.assets.splits import SPLITS
from afford_studio.eval.episode import (HANDLE_ROLLS, HELD_MODES, POSTURES, TURN_MODES, HandleRollMode, HeldMode,
                                        PostureMode, ReachMode, TurnMode)
from afford_studio.eval.checks import (EVAL_JSON_HEAD, EVAL_MD_HEAD, RRD_HEAD, SPATIAL_JSON_HEAD,  # noqa: F401
                                       SPATIAL_PNG_HEAD, SPATIAL_PNG_TAG)
from afford_studio.io import atomic_write_json, atomic_write_text
from afford_studio.policy.variants import default_guidance, same_network, uses_affordance
from afford_studio.robot.state import DEFAULT_REACH, REACH_MODES
from afford_studio.seeds import EVAL_SEED

Backend = Literal["process", "ray", "serial"]
Controller = Literal["checkpoint", "oracle", "wrong", "hold"]
Guidance = Literal["default", "on", "off", "none"]
AffordanceChoice = Literal["transfer", "gt", "none"]
TableName = Literal["auto", "object_specific", "unified", "ablation"]
SplitChoice = Literal[SPLITS + ("train",)]  # the splits of afford_studio.assets.splits, and its "train" alias

# Episode i of an evaluation uses noise seed EVAL_SEED + i, disjoint from every demo's noise seed
# (afford_studio.seeds says for which ranges, tests/test_seeds.py checks it).


def _checkpoint_field(checkpoint: str, name: str, default=None):
    """A config field stored with a checkpoint (policy.json / run.json / state.json), without loading torch."""
    from afford_studio.errors import AffordStudioError, load_json_file

    p = Path(checkpoint)
    for f in (p / "policy.json", p / "run.json", p / "state.json", p.parent / "state.json"):
        if f.is_file():
            try:
                d = load_json_file(f)  # bounded: a huge or endless file is refused, not read
                return (d.get("config") or d).get(name, default)
            except (AffordStudioError, AttributeError):
                return None
    return None


def _checkpoint_variant(checkpoint: str) -> str | None:
    """The variant stored with a checkpoint, without loading torch."""
    return _checkpoint_field(checkpoint, "variant")


def check_source_checkpoint(src) -> None:
    """Open and check the checkpoint of a ``PolicySource`` (files, config, tensor shapes, finite weights)
    before the first episode runs: a bad checkpoint is one ``CheckpointError`` naming the file, exit 2,
    instead of a crash inside every episode."""
    if src.kind != "checkpoint":
        return
    from afford_studio.policy.routing import check_routed

    check_routed(src.path)  # a routed checkpoint's members too


_COUNT_WORDS = {"episodes": "episode", "workers": "worker", "slots": "episode per worker"}


def _check_counts(**counts: int) -> None:
    """Refuse a count below 1 (``--episodes``, ``--workers``, ``--slots``) as a one-line usage error."""
    from afford_studio.errors import UsageError

    for name, v in counts.items():
        if v < 1:
            raise UsageError(f"--{name}", f"needs at least 1 {_COUNT_WORDS[name]}, got {v}")


def _workspace_memory() -> str:
    """The studio workspace's memory for ``--affordance transfer`` without ``--memory`` (announced), or a usage
    error saying how to get one."""
    from afford_studio.errors import UsageError

    memory = default_memory()
    if memory is None:
        raise UsageError("--memory", "--affordance transfer needs --memory DIR (none given and no workspace/memory; "
                                     "run `afford-studio prepare` or `afford-studio memory build`, or use --affordance gt)")
    print(f"eval: using the affordance memory {memory}")
    return memory


def check_eval_outputs(json: str, markdown: str | None, rrd_dir: str | None, checkpoint: str | None,
                       memory: str | None, task: str, episodes: int = 1) -> None:
    """Before the first episode: the reports go outside the checkpoint and the memory (an ``--json``
    of ``RUN/policy.json`` would replace the checkpoint's config), each to its own file, replacing only an
    earlier report of ``eval`` (never a user's file); ``--rrd-dir`` is a folder (or one ``.rrd`` file for
    a one-episode run); and the memory is one every transfer of ``task`` can use (``check_eval_memory``)."""
    from afford_studio.eval.checks import check_eval_memory
    from afford_studio.pathcheck import check_disjoint, check_distinct, check_output_file, check_replaceable

    check_output_file("--json", json)
    check_output_file("--markdown", markdown)
    check_distinct([("--json", json), ("--markdown", markdown)])
    inputs = [("--checkpoint", checkpoint), ("--memory", memory)]
    check_disjoint("--json", json, inputs, out_is_folder=False)
    check_disjoint("--markdown", markdown, inputs, out_is_folder=False)
    check_disjoint("--rrd-dir", rrd_dir, inputs)
    check_replaceable("--json", json, EVAL_JSON_HEAD, "an eval report")
    check_replaceable("--markdown", markdown, EVAL_MD_HEAD, "an eval Markdown table")
    if rrd_dir is not None:
        check_rrd_output(rrd_dir, episodes, [("--json", json), ("--markdown", markdown)])
    if memory is not None:
        check_eval_memory(memory, task)


def check_rrd_output(rrd_dir: str, episodes: int, others) -> None:
    """``--rrd-dir``: a folder (missing, or an existing folder) for one recording per episode, or a path
    ending in ``.rrd`` for a single episode's recording (several episodes would each replace it)."""
    from afford_studio.errors import UsageError
    from afford_studio.pathcheck import check_distinct, check_output_file, check_replaceable, check_writable_folder

    if str(rrd_dir).endswith(".rrd"):
        if episodes > 1:
            raise UsageError("--rrd-dir", f"{rrd_dir} names one recording file but {episodes} episodes would each "
                                          "replace it; give a folder")
        check_output_file("--rrd-dir", rrd_dir)
        check_distinct([*others, ("--rrd-dir", rrd_dir)])
        check_replaceable("--rrd-dir", rrd_dir, RRD_HEAD, "a rerun recording")
    else:
        check_writable_folder("--rrd-dir", rrd_dir)
        check_distinct([*others, ("--rrd-dir", rrd_dir)])


def default_memory() -> str | None:
    """The studio workspace's memory (``afford-studio prepare``), used when ``--memory`` is not given."""
    try:
        from afford_studio.workspace import DEFAULT_WORKSPACE
    except Exception:
        return None
    p = Path(DEFAULT_WORKSPACE) / "memory"
    return str(p) if (p / "index.json").is_file() or (p / "entries").is_dir() else None


def resolve_source(controller: str, checkpoint: str | None, variant: str, guidance: str,
                   guidance_theta: float | None = None, guidance_rate: float | None = None, posture: str = "off",
                   handle_roll: str = "auto", guidance_trajectory: bool = False,
                   guidance_traj_theta: float | None = None, guidance_turn: str = "off",
                   path_progress: float | None = None, reach: str = DEFAULT_REACH, held: str = "auto"):
    """The ``PolicySource`` of an eval command. ``variant`` picks the guidance when ``guidance == default``:
    afforddp -> on, contact_traj -> off (the eta = 1 sampler with guidance disabled: the paper's
    "+ trajectory" row, paired with "+ guidance" draw for draw), others none (eta = 0 DDIM). ``posture``:
    off | arc (``PolicySource.posture``); ``handle_roll``: auto | on | off (``PolicySource.handle_roll``,
    ``on`` refused for a checkpoint whose frame is not the contact frame); ``held``: auto | policy | carry |
    seat (``PolicySource.held``; carry and seat refused for a checkpoint that predicts joint targets, where
    auto does nothing)."""
    from afford_studio.eval.episode import PolicySource

    if controller != "checkpoint":
        return PolicySource(kind=controller)
    from afford_studio.errors import UsageError  # refused arguments: one line, exit code 2

    if not checkpoint:
        raise UsageError("--checkpoint", "eval: --checkpoint DIR is required (or --controller oracle|wrong|hold)")
    if not Path(checkpoint).exists():
        raise UsageError(checkpoint, "checkpoint does not exist")
    stored = _checkpoint_variant(checkpoint)
    if stored is not None and not same_network(stored, variant):
        raise UsageError(checkpoint, f"--variant {variant} does not match the checkpoint's network ({stored})")
    if posture not in POSTURES:
        raise UsageError("--posture", f"unknown posture {posture!r}; choose one of {POSTURES}")
    if handle_roll not in HANDLE_ROLLS:
        raise UsageError("--handle-roll", f"unknown handle roll {handle_roll!r}; choose one of {HANDLE_ROLLS}")
    frame = _checkpoint_field(checkpoint, "frame", "world")
    if handle_roll == "on" and frame != "contact":
        raise UsageError(checkpoint, f"--handle-roll on needs a contact-frame checkpoint; this one's frame is {frame!r}")
    if guidance == "default":
        guidance = default_guidance(variant)
    if guidance_traj_theta is not None and not (math.isfinite(guidance_traj_theta) and guidance_traj_theta > 0):
        raise UsageError("--guidance-traj-theta", f"must be a finite number > 0 (metres), got {guidance_traj_theta}")
    if guidance_traj_theta is not None and not guidance_trajectory:
        raise UsageError("--guidance-traj-theta", "is the trajectory guidance's gate radius: it needs --guidance-trajectory")
    if guidance_trajectory and guidance != "on":
        raise UsageError("--guidance-trajectory", f"trajectory guidance needs guidance on; this run's guidance is {guidance!r}")
    if guidance_turn not in TURN_MODES:
        raise UsageError("--guidance-turn", f"unknown turn mode {guidance_turn!r}; choose one of {TURN_MODES}")
    if guidance_turn != "off" and guidance != "on":
        raise UsageError("--guidance-turn", f"turn guidance needs guidance on; this run's guidance is {guidance!r}")
    if guidance_turn != "off" and _checkpoint_field(checkpoint, "action_space", "joint") not in ("tcp", "path"):
        raise UsageError(checkpoint, "--guidance-turn reads the gripper's rotation from TCP actions; this "
                                     "checkpoint predicts joint targets")
    if path_progress is not None and not (math.isfinite(path_progress) and 0.0 <= path_progress <= 0.05):
        raise UsageError("--path-progress", f"must be in [0, 0.05] metres per control step, got {path_progress}")
    if path_progress and _checkpoint_field(checkpoint, "action_space", "joint") != "path":
        raise UsageError(checkpoint, "--path-progress advances path actions; this checkpoint was not trained "
                                     "with path actions (train --layout path_up)")
    if held not in HELD_MODES:
        raise UsageError("--held", f"unknown held mode {held!r}; choose one of {HELD_MODES}")
    if held in ("carry", "seat") and _checkpoint_field(checkpoint, "action_space", "joint") not in ("tcp", "path"):
        raise UsageError(checkpoint, f"--held {held} moves the TCP targets of a grasp; this checkpoint "
                                     "predicts joint targets")
    if reach not in REACH_MODES:
        raise UsageError("--reach", f"unknown reach mode {reach!r}; choose one of {REACH_MODES}")
    return PolicySource(kind="checkpoint", path=str(checkpoint), guidance=guidance, reach=reach,
                        guidance_theta=guidance_theta, guidance_rate=guidance_rate, posture=posture,
                        handle_roll=handle_roll, guidance_trajectory=bool(guidance_trajectory),
                        guidance_traj_theta=guidance_traj_theta, guidance_turn=guidance_turn,
                        path_progress=None if path_progress is None else float(path_progress), held=held)


def auto_table(table: str, split: str, objects) -> str:
    """The paper table an ``eval`` run is compared with. ``auto`` follows the evaluation's training setting:
    the object-specific table (noise levels) only for a run on one seen object (``--objects``: trained and
    evaluated on that object), the unified table (splits) otherwise, also on ``seen_instance``, whose five
    objects are the unified training set (the shipped checkpoints are unified policies)."""
    if table != "auto":
        return table
    one_object = objects is not None and len(set(map(tuple, objects))) == 1
    return "object_specific" if one_object and split in ("seen_instance", "train") else "unified"


def _print_summary(cell: dict, results, elapsed: float) -> None:
    from afford_studio.eval.tables import single_markdown

    print(single_markdown(cell))
    errs = [r for r in results if r.error]
    if errs:
        print(f"{len(errs)} episode(s) crashed (counted as failures); first error:\n{errs[0].error[-1500:]}", file=sys.stderr)
    print(f"{len(results)} episodes in {elapsed:.1f} s ({elapsed / max(1, len(results)):.1f} s per episode wall)")


def parse_object(text: str) -> tuple[str, int]:
    """``"drawer_cabinet-0"`` -> ``("drawer_cabinet", 0)`` (the catalog's object id)."""
    cat, sep, inst = str(text).rpartition("-")
    if not sep or not cat or not inst.lstrip("-").isdigit():
        from afford_studio.errors import UsageError

        raise UsageError("--objects", f"wants CATEGORY-INSTANCE such as drawer_cabinet-0, got {text!r}")
    return cat, int(inst)


MAX_FAMILY_OFFSET = 300  # instances of a family ``eval --family-offset`` may skip (each one is generated first)


def _check_family_offset(family: str | None, offset: int) -> None:
    """``eval --family-offset``: only with ``--family``, within [0, ``MAX_FAMILY_OFFSET``] (one line, exit 2)."""
    from afford_studio.errors import UsageError

    if offset and family is None:
        raise UsageError("--family-offset", "skips instances of a family: it needs --family")
    if not 0 <= int(offset) <= MAX_FAMILY_OFFSET:
        raise UsageError("--family-offset", f"must be in [0, {MAX_FAMILY_OFFSET}], got {offset}")


def _family(task: str, family: str | None) -> str | None:
    """``family`` checked against the task's held-out families (one line, exit 2, for any other)."""
    if family is None:
        return None
    from afford_studio.assets.families import family_names
    from afford_studio.errors import UsageError

    names = family_names(task)
    if family not in names:
        raise UsageError("--family", f"{family!r} is not a family of {task}; choose one of {', '.join(names)}")
    return family


def eval_seed(seed: int | None, seed_set: str | None) -> int:
    """Noise seed of episode 0: ``seed`` when given, else the seed set's base, else ``EVAL_SEED``."""
    from afford_studio.seeds import EVAL_SET_SEEDS

    if seed_set is not None and seed_set not in EVAL_SET_SEEDS:
        from afford_studio.errors import UsageError

        raise UsageError("--set", f"unknown seed set {seed_set!r}; choose one of {sorted(EVAL_SET_SEEDS)}")
    if seed is not None:
        return int(seed)
    return EVAL_SET_SEEDS[seed_set] if seed_set else EVAL_SEED


def eval_cmd(
    task: str,
    checkpoint: Optional[str] = None,
    variant: Literal["afforddp", "contact", "contact_traj", "dp3"] = "afforddp",
    split: SplitChoice = "seen_instance",
    level: Literal["easy", "median", "hard", "none"] = "easy",
    episodes: int = 30,
    json: str = "eval.json",
    seed: Optional[int] = None,
    set: Optional[Literal["dev", "test"]] = None,
    workers: int = 1,
    slots: int = 1,
    backend: Backend = "process",
    address: Optional[str] = None,
    affordance: AffordanceChoice = "transfer",
    memory: Optional[str] = None,
    guidance: Guidance = "default",
    guidance_theta: Optional[float] = None,
    guidance_rate: Optional[float] = None,
    guidance_trajectory: bool = False,
    guidance_traj_theta: Optional[float] = None,
    guidance_turn: TurnMode = "off",
    path_progress: Optional[float] = None,
    reach: ReachMode = DEFAULT_REACH,
    posture: PostureMode = "off",
    held: HeldMode = "auto",
    handle_roll: HandleRollMode = "auto",
    controller: Controller = "checkpoint",
    categories: tuple[str, ...] = (),
    objects: tuple[str, ...] = (),
    family: Optional[str] = None,
    family_offset: int = 0,
    max_steps: int = 0,
    rrd_dir: Optional[str] = None,
    trace: bool = False,
    table: TableName = "auto",
    markdown: Optional[str] = None,
    render: Literal["auto", "on", "off"] = "auto",
    progress: bool = True,
) -> dict:
    """Closed-loop success rate of one policy on one task / split / noise level, with a 95% Wilson interval.

    Episode i runs on object ``i mod 5`` of the split with noise seed ``seed + i`` (results are a function of
    the spec, identical on every backend). ``--backend ray --address HOST:PORT`` runs on a Ray cluster whose
    nodes have this package installed; ``--backend ray`` alone starts a local Ray with ``--workers`` CPUs.
    ``--affordance transfer`` needs ``--memory`` (the affordance memory folder); ``gt`` uses the ground truth.
    ``--controller oracle`` replays the scripted expert (a check of the runner and the success tests).

    Args:
        task: a registered task (OpenDoor, PullDrawer, ...: afford_studio/tasks).
        checkpoint: policy checkpoint folder (from the policy trainer).
        variant: afforddp (guidance on), contact_traj (same network, no guidance), contact, dp3.
        split: object split.
        level: noise level.
        episodes: number of episodes.
        json: where the JSON report goes (per-episode results + summary cell).
        seed: noise seed of episode 0 (episode i uses seed + i; default 500000, or the --set's base; always
            disjoint from the collector's seeds).
        set: the closed-loop seed protocol: dev (tune here) or test (report here, never tune): noise seeds from
            600000 / 700000 and, on the unseen splits, 15 new instances of that set from the generators.
        workers: parallel worker processes (or local Ray CPUs).
        slots: episodes each worker runs side by side (sub-scenes, their policy calls batched into one forward
            pass); an episode's result depends on its spec and the slot count only.
        backend: process (spawn pool), ray, or serial (in this process).
        address: Ray cluster address ("auto" = the running local cluster).
        affordance: where the policy's affordance comes from.
        memory: affordance memory folder (for --affordance transfer; default: workspace/memory if present).
        guidance: default (from --variant), on, off (eta=1 sampler, guidance disabled), none (eta=0 DDIM).
        guidance_theta: override the guidance gate radius (m).
        guidance_rate: override the guidance mix rate g.
        guidance_trajectory: also guide the closed-gripper steps near the transferred trajectory onto it
            (post-contact trajectory guidance, GuidanceConfig.trajectory; needs guidance on).
        guidance_traj_theta: override the trajectory term's gate radius (m, default 0.05; needs guidance on).
        guidance_turn: while the handle is held, make the gripper turn about the vertical as the transferred
            trajectory's tangent turns: guide = a guidance term (GuidanceConfig.turn), project = turn the
            sampled rows' rotations onto it (GuidanceConfig.turn_project); TCP-action checkpoints, guidance on.
        path_progress: metres per control step (path-action checkpoints; default 0.004 for them, 0 = off):
            while the handle is held, the sampled targets advance along the transferred trajectory at least
            this fast (ExecutionConfig.path_progress).
        reach: TCP-action checkpoints: what the IK turning TCP targets into joint targets gives up when a target
            cannot be reached exactly: position_first (the default) = a closing or holding target blocked by a
            joint limit keeps its position and the orientation gives; pose = always the full-pose solve (the
            executor before; ExecutionConfig.reach).
        posture: arc = a TCP-space policy grasps with the arm posture (elbow swivel) chosen from the
            transferred affordance so the predicted opening stays inside the joint limits; pitch = it turns
            its grasp about a handle bar parallel to the hinge by the angle the arm can follow through the
            predicted opening; off = plain IK.
        held: what a TCP-space policy's targets do at and after the grasp: seat = on a drop-down door, the
            closing targets moved along their approach so the bar sits between the finger pads, not at
            their tips; policy = as predicted; carry = the grasp pose carried about the transferred
            trajectory's fitted hinge by the angle of each predicted position (the policy sets how far and
            how fast; the turn stays the door's); auto = seat for a TCP-space checkpoint.
        handle_roll: on = a contact-frame checkpoint turns its frame a quarter about the pull where the detected
            handle bar stands upright (a vertical bar seen as the level bars it was trained on); off = never;
            auto = on for contact-frame checkpoints.
        controller: checkpoint, or a scripted reference (oracle / wrong / hold).
        categories: only these object categories of the split.
        objects: only these objects of the split, as CATEGORY-INSTANCE (e.g. drawer_cabinet-0: the
            object-specific setting, evaluated on the one object the policy was trained on).
        family: a held-out object family (afford-studio objects families) instead of --split: its 15 instances
            of the --set (default test), split "family"; the shipped memory and checkpoints hold none of them
            (a families-protocol checkpoint holds other instances of its training families).
        family_offset: with --family, skip the set's first instances of the family: 15 takes the 15 after the
            family cell's own, which no family cell has used (0 to 300).
        max_steps: control-step limit (0 = the task default).
        rrd_dir: write one rerun recording per episode into this folder.
        trace: keep per-step traces in the JSON (large).
        table: which paper table the number is compared with (auto: object_specific for a run on one
            seen object given by --objects, unified otherwise).
        markdown: also write the one-row Markdown table here.
        render: camera rendering (off: physics only, for scripted controllers with --affordance gt).
        progress: show a progress bar.
    """
    from afford_studio.eval.episode import RunOptions
    from afford_studio.eval.runner import make_specs, run_episodes
    from afford_studio.eval.tables import make_cell, rate_of, single_markdown

    src = resolve_source(controller, checkpoint, variant, guidance, guidance_theta, guidance_rate, posture, handle_roll,
                         guidance_trajectory, guidance_traj_theta, guidance_turn, path_progress, reach, held)
    _check_counts(episodes=episodes, workers=workers)
    _check_family_offset(family, family_offset)
    check_source_checkpoint(src)
    uses_aff = controller == "checkpoint" and uses_affordance(variant)
    if affordance == "transfer" and uses_aff and not memory:
        memory = _workspace_memory()
    check_eval_outputs(json, markdown, rrd_dir, checkpoint if controller == "checkpoint" else None,
                       memory if affordance == "transfer" and uses_aff else None, task)
    seed = eval_seed(seed, set)
    from afford_studio.eval.checks import check_counts

    check_counts(episodes, workers, max_steps, seed=seed)  # a negative seed would crash every episode
    specs = make_specs(task, split, level, episodes, seed=seed, affordance=affordance if uses_aff else "none",
                       max_steps=max_steps, categories=list(categories) or None,
                       objects=[parse_object(o) for o in objects] or None, seed_set=set, family=_family(task, family),
                       family_offset=int(family_offset))
    if rrd_dir is not None:  # one file only for a single episode: the episode count is known here
        check_rrd_output(rrd_dir, len(specs), [("--json", json), ("--markdown", markdown)])
    opts = RunOptions(memory=memory, rrd=rrd_dir, keep_trace=trace, render=render)
    t0 = time.perf_counter()
    label = f"{specs[0].task} {variant if controller == 'checkpoint' else controller} {split} {level}"
    _check_counts(slots=slots)
    results = run_episodes(specs, src, opts, workers=workers, backend=backend, address=address, progress=progress, desc=label,
                           slots=slots)
    elapsed = time.perf_counter() - t0
    rate = rate_of(results)
    evaluated = [(sp.category, sp.instance) for sp in specs] if objects else None
    cell = make_cell(auto_table(table, specs[0].split, evaluated), specs[0].task, variant if controller == "checkpoint" else controller,
                     specs[0].split, level, rate, checkpoint=checkpoint, guidance=src.guidance, affordance=affordance,
                     controller=controller)
    if posture != "off":
        cell["posture"] = posture
    if handle_roll != "auto":
        cell["handle_roll"] = handle_roll
    if held != "auto":
        cell["held"] = held
    if family_offset:
        cell["family_offset"] = int(family_offset)
    if src.guidance_trajectory:
        cell["guidance_trajectory"] = True if src.guidance_traj_theta is None else float(src.guidance_traj_theta)
    if src.guidance_turn != "off":
        cell["guidance_turn"] = src.guidance_turn
    if src.path_progress is not None:
        cell["path_progress"] = src.path_progress
    cell["reach"] = src.reach
    args = dict(task=task, checkpoint=checkpoint, variant=variant, split=split, level=level, episodes=episodes,
                objects=list(objects), seed=seed, set=set, workers=workers, slots=slots, backend=backend, address=address,
                affordance=affordance, memory=memory, guidance=src.guidance, guidance_trajectory=src.guidance_trajectory,
                guidance_traj_theta=src.guidance_traj_theta, guidance_turn=src.guidance_turn,
                path_progress=src.path_progress, reach=src.reach, posture=posture, held=held, handle_roll=handle_roll, controller=controller, max_steps=max_steps,
                family=family, family_offset=int(family_offset))
    report = {"cell": cell, "args": args, "elapsed_s": elapsed, "episodes": [r.to_dict(trace=trace) for r in results],
              "markdown": single_markdown(cell)}
    atomic_write_json(json, report)
    if markdown:
        atomic_write_text(markdown, single_markdown(cell))
    _print_summary(cell, results, elapsed)
    print(f"wrote {json}")
    if results and all(r.error for r in results):
        print(f"eval: every one of the {len(results)} episodes crashed; the rate above measures nothing",
              file=sys.stderr)
        raise SystemExit(1)
    return report


# ---------------------------------------------------------------------------------------------- replay
def check_rrd_file(file: str) -> None:
    """Refuse (``UsageError``) anything but a regular file that starts with rerun's ``RRF`` magic: a JSON or
    PNG given by mistake, a folder, a FIFO (which would block the reader) or a link to a device."""
    import os
    import stat

    from afford_studio.errors import UsageError

    try:
        st = os.stat(file)
    except FileNotFoundError:
        raise UsageError(file, "no such file") from None
    except OSError as exc:
        raise UsageError(file, f"cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise UsageError(file, "not a regular file (a rerun recording .rrd is expected)")
    with open(file, "rb") as f:
        magic = f.read(4)
    if not magic.startswith(b"RRF"):
        raise UsageError(file, "not a rerun recording (an .rrd file starts with 'RRF'; "
                               f"this one starts with {magic!r})")


def replay(
    file: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="FILE.rrd")],
    port: int = 9090,
    grpc_port: int = 0,
    bind: str = "127.0.0.1",
    seconds: float = 0.0,
    summary: bool = True,
    analytics_off: bool = True,
) -> None:
    """Open an ``.rrd`` rollout recording in rerun's bundled web viewer (served locally; prints the URL).

    The viewer is the rerun binary, run as a child process bound to ``--bind`` (loopback by default); it is
    stopped on Ctrl-C, after ``--seconds`` (0 = until interrupted), or when this command exits.

    Args:
        file: the .rrd file.
        port: HTTP port of the web viewer (0 = any free port).
        grpc_port: gRPC port the viewer reads the recording from (0 = any free port).
        bind: address to listen on; keep 127.0.0.1 unless you mean to expose it.
        seconds: stop after this many seconds (0 = run until Ctrl-C).
        summary: print the entities of the recording first (read with rerun's own reader).
        analytics_off: run ``rerun analytics disable`` before starting the viewer.
    """
    from afford_studio.eval.rerun_log import RerunWebViewer, summarize_rrd

    check_rrd_file(file)
    if summary:
        print("\n".join(l for l in summarize_rrd(file).splitlines() if "_geometries/" not in l))
    viewer = RerunWebViewer(file, bind=bind, web_port=port, grpc_port=grpc_port, analytics_off=analytics_off)
    viewer.serve(seconds)


# ---------------------------------------------------------------------------------------------- spatial map
def spatial_map(
    checkpoint: Optional[str] = None,
    task: str = "PullDrawer",
    variant: Literal["afforddp", "contact", "contact_traj", "dp3"] = "afforddp",
    positions: int = 1000,
    category: Optional[str] = None,
    instance: Optional[int] = None,
    half_extent: tuple[float, float] = (0.10, 0.20),
    center: Optional[tuple[float, float]] = None,
    level: Literal["easy", "median", "hard", "none"] = "easy",
    demo_seeds: int = 30,
    demo_level: Literal["easy", "median", "hard", "none"] = "easy",
    demo_positions: Optional[str] = None,
    demos: Optional[str] = None,
    affordance: AffordanceChoice = "transfer",
    memory: Optional[str] = None,
    guidance: Guidance = "default",
    controller: Controller = "checkpoint",
    seed: int = EVAL_SEED,
    workers: int = 1,
    backend: Backend = "process",
    address: Optional[str] = None,
    max_steps: int = 0,
    out: str = "spatial_map.png",
    json: Optional[str] = None,
    render: Literal["auto", "on", "off"] = "auto",
    progress: bool = True,
) -> dict:
    """Spatial generalization map: the object at many random positions, success per position, PNG scatter.

    The object (default: the task's first training object) is placed with its frame origin at positions drawn
    uniformly in ``center +- half_extent`` (world x, y; default centre = its nominal position); robot and yaw
    noise follow ``--level``. The training demonstrations' object positions are overlaid: read from
    ``--demo-positions`` (a JSON list of [x, y] or an eval/dataset JSON with ``object_xy`` entries) or
    recomputed for noise seeds ``0..demo_seeds-1`` at ``--demo-level`` (the recorder's seeds). The number of
    successes is printed (paper: DP3 65 / 1000, AffordDP 170 / 1000 on PullDrawer).

    Args:
        checkpoint: policy checkpoint folder.
        task: task.
        variant: policy variant (selects guidance, see eval).
        positions: number of object positions.
        category: object category (default: the first training object's).
        instance: object instance seed (default: the first training object's).
        half_extent: half size (m) of the sampled rectangle in x and y.
        center: centre of the rectangle (default: the object's nominal position).
        level: noise level of everything but the object position.
        demo_seeds: number of demo noise seeds to recompute positions for.
        demo_level: noise level the demos were recorded at.
        demo_positions: file with the demos' object positions.
        demos: the demonstrations' zarr replay store: positions recomputed from its episodes' noise seeds.
        affordance: transfer, gt or none.
        memory: affordance memory folder.
        guidance: see eval.
        controller: checkpoint or a scripted reference.
        seed: seed of the position draw and of episode 0.
        workers: parallel workers.
        backend: process, ray or serial.
        address: Ray address.
        max_steps: control-step limit.
        out: PNG path.
        json: JSON path (default: next to the PNG).
        render: camera rendering (off: physics only, for scripted controllers with --affordance gt).
        progress: progress bar.
    """
    import numpy as np

    from afford_studio.assets.splits import normalize_task, task_splits
    from afford_studio.eval.episode import EpisodeSpec, RunOptions
    from afford_studio.eval.runner import run_episodes
    from afford_studio.eval.spatial import plot_spatial_map, sample_positions
    from afford_studio.eval.tables import rate_of

    task = normalize_task(task)
    ents = task_splits(task, "seen_instance")
    e0 = next((e for e in ents if (category is None or e.category == category) and (instance is None or e.seed == instance)), None)
    if e0 is None:
        from afford_studio.errors import UsageError

        raise UsageError("--category/--instance", f"no training object {category}-{instance} for {task}")
    check_spatial_values(positions, workers, max_steps, seed, demo_seeds, half_extent, center)
    nominal = _nominal_object_xy(e0)
    c = np.asarray(center if center is not None else nominal, dtype=float)
    xy = sample_positions(positions, c, half_extent, seed=seed)
    src = resolve_source(controller, checkpoint, variant, guidance)
    check_source_checkpoint(src)
    uses_aff = controller == "checkpoint" and uses_affordance(variant)
    if affordance == "transfer" and uses_aff and not memory:
        memory = default_memory()
        if memory is None:
            from afford_studio.errors import UsageError

            raise UsageError("--memory", "--affordance transfer needs --memory DIR (or --affordance gt)")
    jp = json or str(Path(out).with_suffix(".json"))
    check_spatial_outputs(out, jp, [("--checkpoint", checkpoint if controller == "checkpoint" else None),
                                    ("--memory", memory if affordance == "transfer" and uses_aff else None),
                                    ("--demos", demos), ("--demo-positions", demo_positions)])
    if affordance == "transfer" and uses_aff:
        from afford_studio.eval.checks import check_eval_memory

        check_eval_memory(memory, task)
    # the demos' positions before any episode: a bad --demo-positions / --demos is refused first
    demo_xy = _demo_positions(task, e0, demo_positions, demo_seeds, demo_level, demos)
    specs = [EpisodeSpec(task=task, category=e0.category, instance=int(e0.seed), split="seen_instance", level=level,
                         seed=seed + i, part=e0.part, affordance=affordance if uses_aff else "none",
                         object_xy=(float(p[0]), float(p[1])), max_steps=max_steps, episode=i) for i, p in enumerate(xy)]
    t0 = time.perf_counter()
    results = run_episodes(specs, src, RunOptions(memory=memory, keep_trace=False, render=render), workers=workers, backend=backend,
                           address=address, progress=progress, desc=f"spatial {task}")
    succ = np.array([r.success and not r.error for r in results])
    label = variant if controller == "checkpoint" else controller
    png = plot_spatial_map(xy, succ, out, demo_xy, title=f"{task} {e0.object_id} {label}")
    rate = rate_of(results)
    from afford_studio.eval.stats import PAPER, VARIANT_TO_PAPER

    paper_row = PAPER["spatial"].get(task, {}).get(VARIANT_TO_PAPER.get(variant, "")) if controller == "checkpoint" else None
    paper = None if paper_row is None else paper_row[0]
    report = {"task": task, "object": e0.object_id, "variant": label, "checkpoint": checkpoint, "positions": xy.tolist(),
              "success": succ.tolist(), "successes": int(succ.sum()), "n": len(succ), "rate": rate.to_dict(),
              "paper_successes_of_1000": paper, "demo_positions": None if demo_xy is None else np.asarray(demo_xy).tolist(),
              "center": c.tolist(), "half_extent": list(half_extent), "elapsed_s": time.perf_counter() - t0,
              "errors": sum(bool(r.error) for r in results), "png": png}
    atomic_write_json(jp, report)
    print(f"{task} {e0.object_id} {label}: {int(succ.sum())} successes of {len(succ)} positions ({rate.fmt()})"
          + (f"; paper {paper} of 1000" if paper is not None else ""))
    print(f"wrote {png} and {jp}")
    return report


def check_spatial_values(positions: int, workers: int, max_steps: int, seed: int, demo_seeds: int,
                         half_extent, center) -> None:
    """``spatial-map``'s numbers before any work: counts in range, the sampled rectangle finite, its half
    sizes in (0, 2] m and its centre within 5 m of the robot (outside the table an episode measures nothing)."""
    import math

    from afford_studio.errors import UsageError
    from afford_studio.eval.checks import check_counts

    for opt, v, lo, hi in (("--positions", positions, 1, 1 << 20), ("--demo-seeds", demo_seeds, 0, 1 << 16)):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise UsageError(opt, f"must be an integer in [{lo}, {hi}], got {v!r}")
    check_counts(1, workers, max_steps, seed=seed)
    if not all(isinstance(h, (int, float)) and math.isfinite(h) and 0 < h <= 2 for h in half_extent):
        raise UsageError("--half-extent", f"must be two finite half sizes in (0, 2] m, got {tuple(half_extent)}")
    if center is not None and not all(isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= 5 for v in center):
        raise UsageError("--center", f"must be two finite coordinates within 5 m of the robot, got {tuple(center)}")


def check_spatial_outputs(out: str, jp: str, inputs) -> None:
    """``spatial-map``'s PNG and JSON: files (not a folder, FIFO or under a file), two different files,
    outside every input, replacing only an earlier map of ``spatial-map`` (never a user's file)."""
    from afford_studio.pathcheck import check_disjoint, check_distinct, check_output_file, check_replaceable

    check_output_file("--out", out)
    check_output_file("--json", jp)
    check_distinct([("--out", out), ("--json", jp)])
    check_disjoint("--out", out, inputs, out_is_folder=False)
    check_disjoint("--json", jp, inputs, out_is_folder=False)
    check_replaceable("--out", out, SPATIAL_PNG_HEAD, "a spatial-map PNG")
    check_replaceable("--json", jp, SPATIAL_JSON_HEAD, "a spatial-map report")


def load_demo_positions(path: str):
    """The (N, 2) object x, y of ``--demo-positions``: a bounded JSON file holding a list of [x, y], or an
    eval / spatial-map report with ``demo_positions`` or ``episodes[].object_xy``; finite, within 5 m."""
    import numpy as np

    from afford_studio.errors import UsageError, load_json_file

    d = load_json_file(path, UsageError)
    if isinstance(d, dict):
        eps = d.get("episodes", [])
        d = d.get("demo_positions") or [e.get("object_xy") for e in (eps if isinstance(eps, list) else [])
                                         if isinstance(e, dict) and e.get("object_xy")]
    try:
        a = np.asarray(d, dtype=float)
    except (TypeError, ValueError, OverflowError):
        a = None
    if a is None or a.ndim != 2 or a.shape[1] != 2 or len(a) == 0:
        raise UsageError(path, "holds no list of [x, y] object positions (--demo-positions)")
    if not np.all(np.isfinite(a)) or np.abs(a).max() > 5:
        raise UsageError(path, "holds an object position that is not finite or lies more than 5 m from the robot")
    return a


def _nominal_object_xy(entry) -> tuple[float, float]:
    """World x, y of the object frame at its nominal (noise-free) placement."""
    from afford_studio.assets.catalog import get_asset
    from afford_studio.sim.tasks import nominal_object_pose

    inst = get_asset(entry.category, entry.seed)
    T = nominal_object_pose(inst, inst.part(entry.part))
    return float(T[0, 3]), float(T[1, 3])


def _demo_positions(task: str, entry, path: str | None, n: int, level: str, demos: str | None = None):
    """Object x, y of the training demos: from a positions file, from a demo zarr (its episodes' noise seeds,
    replayed physics-only), or recomputed for noise seeds 0..n-1 (the collector's seeds for collection seed 0)."""
    import numpy as np

    if path:
        return load_demo_positions(path)
    plan: list[tuple[int, str]] = []
    if demos:
        from afford_studio.data.replay import episode_infos

        for e in episode_infos(demos):
            if e.get("task") == task and e.get("category") == entry.category and int(e.get("seed", -1)) == int(entry.seed):
                plan.append((int(e["noise_seed"]), str(e.get("level", level))))
    else:
        plan = [(s, level) for s in range(max(0, n))]
    if not plan:
        return None
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv

    out = []
    envs: dict[str, TaskEnv] = {}
    for s, lv in plan:
        env = envs.get(lv)
        if env is None:
            env = envs[lv] = TaskEnv(task, entry, level=lv, seed=0, sim_config=SimConfig(render="off"), n_points=16)
        env.reset(seed=s)
        out.append(env.object_pose[:2, 3].copy())
    for env in envs.values():
        env.close()
    return np.asarray(out)
